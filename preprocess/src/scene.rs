//! Finding recordings and grouping them into scenes (recording.md: every
//! file whose `scene` record has the same id; a file without the record is
//! a scene of its own, named after the file).
//!
//! A rosbag2 bag (a directory with `metadata.yaml` and its `*.mcap` files,
//! as `ros2 bag record -s mcap` leaves it) is one scene named after the
//! directory, its files the parts in the order of `relative_file_paths`.
//! Without a `scene` record the kind comes from the content (registered
//! depth and dynamic transforms from a camera that is not the fixed
//! zivid-ros one: a sequence; otherwise stills) and the role is `fold`; a scene map (`--scenes FILE`) overrides id, kind and role per input.

use crate::error::{InputError, PreprocessError};
use crate::recording::{Recording, BAG_EXTENSION};
use crate::source::hash_input;
use crate::streams::{StreamMap, TopicSettings};
use donkit_schemas::meta::{SceneId, SceneKind, SceneRecord, SceneRole, MCAP_EXTENSION, PARTIAL_SUFFIX, SCENE_RECORD};
use std::collections::{BTreeMap, BTreeSet};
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
    /// Which topics are colour, depth, calibration and transforms.
    pub streams: StreamMap,
}

pub use donkit_format::manifest::Warning;

/// The rosbag2 metadata file that makes a directory a bag.
pub const BAG_METADATA: &str = "metadata.yaml";

pub use donkit_format::settings::{SceneMap, SceneMapEntry};

/// Read and check a scene map file (`--scenes FILE`, TOML).
pub fn load_scene_map(path: &Path) -> Result<SceneMap, PreprocessError> {
    let bad = |reason: String| PreprocessError::Settings { reason: format!("scene map {}: {reason}", path.display()) };
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let mut m: SceneMap = toml::from_str(&text).map_err(|e| bad(e.to_string()))?;
    path.clone_into(&mut m.path);
    m.check().map_err(|e| bad(e.reason))?;
    Ok(m)
}

/// Topic → its encoding and schema, as errors describe them.
type TopicTypes = BTreeMap<String, String>;

/// A recording found on disk, before it is opened.
struct Found {
    path: PathBuf,
    rel: String,
    /// The bag it belongs to: (name, part).
    bag: Option<(String, u32)>,
}

/// The file names a bag's `metadata.yaml` lists under
/// `relative_file_paths` (empty when it lists none), after checking its
/// storage and compression; `meta` names the file in errors.
fn bag_listed_files(text: &str, meta: &Path) -> Result<Vec<String>, InputError> {
    let bag_err = |reason: String| InputError::Bag { path: meta.to_owned(), reason };
    // The few keys we need, without a YAML library: `storage_identifier: X`
    // and the list under `relative_file_paths:`.
    let mut storage = None;
    let mut compression = (String::new(), String::new());
    let mut files = Vec::new();
    let mut in_list = false;
    let value = |v: &str| v.trim().trim_matches(['"', '\'']).to_owned();
    for line in text.lines() {
        let t = line.trim();
        if let Some(v) = t.strip_prefix("storage_identifier:") {
            storage = Some(value(v));
        }
        if let Some(v) = t.strip_prefix("compression_mode:") {
            compression.0 = value(v);
        }
        if let Some(v) = t.strip_prefix("compression_format:") {
            compression.1 = value(v);
        }
        if t.starts_with("relative_file_paths:") {
            in_list = true;
            continue;
        }
        if in_list {
            if let Some(item) = t.strip_prefix("- ") {
                files.push(item.trim().trim_matches(['"', '\'']).to_owned());
                continue;
            }
            in_list = false;
        }
    }
    match storage.as_deref() {
        Some("mcap") | None => {}
        Some(other) => {
            return Err(bag_err(format!(
                "storage `{other}` is not read; convert the bag with `ros2 bag convert` to storage `mcap`"
            )))
        }
    }
    if !compression.0.is_empty() && !compression.0.eq_ignore_ascii_case("none") {
        return Err(bag_err(format!(
            "the bag is compressed by rosbag2 (compression_mode {}, format {}); write an uncompressed copy with \
             `ros2 bag convert` (MCAP's own chunk compression is read as it is)",
            compression.0, compression.1
        )));
    }
    Ok(files)
}

/// `<name>_0.mcap`, `<name>_1.mcap`, …, `<name>_10.mcap` in number order:
/// the parts of a bag whose metadata lists none.
fn sort_bag_parts(found: &mut [PathBuf]) {
    found.sort_by_key(|p| {
        let stem = p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        let n = stem.rsplit_once('_').and_then(|(_, n)| n.parse::<u64>().ok()).unwrap_or(0);
        (n, stem)
    });
}

/// The parts of a bag checked: MCAP files, present (`exists`), at least one.
fn check_bag_parts(paths: &[PathBuf], meta: &Path, exists: impl Fn(&Path) -> bool) -> Result<(), InputError> {
    let bag_err = |reason: String| InputError::Bag { path: meta.to_owned(), reason };
    for p in paths {
        if p.extension().and_then(|e| e.to_str()) != Some(MCAP_EXTENSION) {
            return Err(bag_err(format!("file `{}` is not an MCAP file", p.display())));
        }
        if !exists(p) {
            return Err(bag_err(format!("file `{}` listed in the metadata is missing", p.display())));
        }
    }
    if paths.is_empty() {
        return Err(bag_err("the bag has no .mcap file".into()));
    }
    Ok(())
}

/// The `.mcap` files of a bag directory, in `relative_file_paths` order.
fn bag_files(dir: &Path) -> Result<Vec<PathBuf>, InputError> {
    let meta = dir.join(BAG_METADATA);
    let text = std::fs::read_to_string(&meta).map_err(|source| InputError::Io { path: meta.clone(), source })?;
    let files = bag_listed_files(&text, &meta)?;
    let bag_err = |reason: String| InputError::Bag { path: meta.clone(), reason };
    let mut paths = Vec::with_capacity(files.len());
    for f in &files {
        paths.push(inside(dir, f).map_err(bag_err)?);
    }
    if paths.is_empty() {
        paths = std::fs::read_dir(dir)
            .map_err(|source| InputError::Io { path: dir.to_owned(), source })?
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| p.extension().and_then(|e| e.to_str()) == Some(MCAP_EXTENSION))
            .collect();
        sort_bag_parts(&mut paths);
    }
    check_bag_parts(&paths, &meta, Path::is_file)?;
    Ok(paths)
}

/// `dir/name` for a file name a bag's metadata lists, refused when it could
/// leave the bag's directory: an absolute path, a `..` component, or a
/// symbolic link that resolves outside (a bag is untrusted input).
fn inside(dir: &Path, name: &str) -> Result<PathBuf, String> {
    let rel = plain_relative(name)?;
    let path = dir.join(rel);
    // Where the file exists, its real location must be inside the real directory too.
    if let (Ok(real), Ok(real_dir)) = (path.canonicalize(), dir.canonicalize()) {
        if !real.starts_with(&real_dir) {
            return Err(format!(
                "relative_file_paths entry `{name}` resolves to {}, outside the bag's directory",
                real.display()
            ));
        }
    }
    Ok(path)
}

/// `name` as a relative path of plain components only (no root, no `..`).
fn plain_relative(name: &str) -> Result<&Path, String> {
    use std::path::Component;
    let rel = Path::new(name);
    let plain = rel.components().all(|c| matches!(c, Component::Normal(_) | Component::CurDir));
    if name.is_empty() || !plain {
        return Err(format!(
            "relative_file_paths entry `{}` is not a path inside the bag's directory",
            name.escape_default()
        ));
    }
    Ok(rel)
}

fn rel_of(root: &Path, p: &Path) -> String {
    if root.is_dir() {
        p.strip_prefix(root).unwrap_or(p).to_string_lossy().into_owned()
    } else {
        p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default()
    }
}

fn add_bag(root: &Path, dir: &Path, out: &mut Vec<Found>) -> Result<(), InputError> {
    let name = dir
        .canonicalize()
        .unwrap_or_else(|_| dir.to_owned())
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    for (i, p) in bag_files(dir)?.into_iter().enumerate() {
        let rel = if root == dir {
            format!("{name}/{}", p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default())
        } else {
            rel_of(root, &p)
        };
        out.push(Found { path: p, rel, bag: Some((name.clone(), u32::try_from(i).unwrap_or(u32::MAX))) });
    }
    Ok(())
}

fn walk(root: &Path, dir: &Path, out: &mut Vec<Found>, warnings: &mut Vec<Warning>) -> Result<(), InputError> {
    if dir.join(BAG_METADATA).is_file() {
        return add_bag(root, dir, out);
    }
    let io = |source| InputError::Io { path: dir.to_owned(), source };
    let mut entries: Vec<_> = std::fs::read_dir(dir).map_err(io)?.collect::<Result<_, _>>().map_err(io)?;
    entries.sort_by_key(std::fs::DirEntry::file_name);
    for e in entries {
        let p = e.path();
        if e.file_type().map_err(io)?.is_dir() {
            walk(root, &p, out, warnings)?;
            continue;
        }
        let rel = rel_of(root, &p);
        if p.to_string_lossy().ends_with(PARTIAL_SUFFIX) {
            warnings.push(Warning {
                file: rel,
                message: "unfinished recording skipped (run `recorder recover` on it)".into(),
            });
        } else if matches!(p.extension().and_then(|e| e.to_str()), Some(e) if e == MCAP_EXTENSION || e == BAG_EXTENSION)
        {
            out.push(Found { path: p, rel, bag: None });
        }
    }
    Ok(())
}

/// The objects under a store's prefix as the directory tree they name
/// (`a/b.mcap` is the file `b.mcap` of the directory `a`), walked with the
/// rules of a local directory: bags where a `metadata.yaml` is, files in
/// name order, `.part` files skipped with a warning.
struct Listing {
    remote: donkit_storage::Remote,
    /// Every object name under the prefix.
    names: BTreeSet<String>,
}

impl Listing {
    fn path(&self, rel: &str) -> PathBuf {
        PathBuf::from(self.remote.url(rel))
    }

    /// The entries of the directory `dir` (`""`: the root): name → is a directory.
    fn entries(&self, dir: &str) -> BTreeMap<String, bool> {
        let base = if dir.is_empty() { String::new() } else { format!("{dir}/") };
        let mut out = BTreeMap::new();
        for n in self.names.range(base.clone()..).take_while(|n| n.starts_with(&base)) {
            match n[base.len()..].split_once('/') {
                Some((sub, _)) => {
                    out.insert(sub.to_owned(), true);
                }
                None => {
                    out.entry(n[base.len()..].to_owned()).or_insert(false);
                }
            }
        }
        out
    }

    fn join(dir: &str, name: &str) -> String {
        if dir.is_empty() {
            name.to_owned()
        } else {
            format!("{dir}/{name}")
        }
    }

    fn walk(
        &self,
        dir: &str,
        root_name: &str,
        out: &mut Vec<Found>,
        warnings: &mut Vec<Warning>,
    ) -> Result<(), InputError> {
        let meta = Self::join(dir, BAG_METADATA);
        if self.names.contains(&meta) {
            return self.add_bag(dir, root_name, out);
        }
        for (name, is_dir) in self.entries(dir) {
            let rel = Self::join(dir, &name);
            if is_dir {
                self.walk(&rel, root_name, out, warnings)?;
            } else if name.ends_with(PARTIAL_SUFFIX) {
                warnings.push(Warning {
                    file: rel,
                    message: "unfinished recording skipped (run `recorder recover` on it)".into(),
                });
            } else if matches!(Path::new(&name).extension().and_then(|e| e.to_str()), Some(e) if e == MCAP_EXTENSION || e == BAG_EXTENSION)
            {
                out.push(Found { path: self.path(&rel), rel, bag: None });
            }
        }
        Ok(())
    }

    fn add_bag(&self, dir: &str, root_name: &str, out: &mut Vec<Found>) -> Result<(), InputError> {
        let meta_rel = Self::join(dir, BAG_METADATA);
        let meta = self.path(&meta_rel);
        let text = self.remote.get(&meta_rel)?;
        let text = String::from_utf8_lossy(&text);
        let bag_err = |reason: String| InputError::Bag { path: meta.clone(), reason };
        let mut rels = Vec::new();
        for f in bag_listed_files(&text, &meta)? {
            let rel = plain_relative(&f).map_err(bag_err)?;
            rels.push(Self::join(dir, &rel.to_string_lossy()));
        }
        if rels.is_empty() {
            let mut found: Vec<PathBuf> = self
                .entries(dir)
                .into_iter()
                .filter(|(n, is_dir)| {
                    !is_dir && Path::new(n).extension().and_then(|e| e.to_str()) == Some(MCAP_EXTENSION)
                })
                .map(|(n, _)| PathBuf::from(Self::join(dir, &n)))
                .collect();
            sort_bag_parts(&mut found);
            rels = found.into_iter().map(|p| p.to_string_lossy().into_owned()).collect();
        }
        let as_paths: Vec<PathBuf> = rels.iter().map(PathBuf::from).collect();
        check_bag_parts(&as_paths, &meta, |p| self.names.contains(&*p.to_string_lossy()))?;
        let name = if dir.is_empty() { root_name.to_owned() } else { dir.rsplit('/').next().unwrap_or(dir).to_owned() };
        for (i, rel) in rels.into_iter().enumerate() {
            let file = rel.rsplit('/').next().unwrap_or(&rel).to_owned();
            let shown = if dir.is_empty() { format!("{name}/{file}") } else { rel.clone() };
            out.push(Found {
                path: self.path(&rel),
                rel: shown,
                bag: Some((name.clone(), u32::try_from(i).unwrap_or(u32::MAX))),
            });
        }
        Ok(())
    }
}

/// The recordings under a store URL: the objects under its prefix, or the
/// one object it names.
fn walk_remote(url: &str, out: &mut Vec<Found>, warnings: &mut Vec<Warning>) -> Result<(), InputError> {
    let donkit_storage::Location::Remote(remote) = donkit_storage::Location::parse(url)? else {
        unreachable!("walk_remote is given URLs of stores")
    };
    let names: BTreeSet<String> = remote.list("")?.into_iter().map(|o| o.rel).collect();
    let root_name = url.trim_end_matches('/').rsplit('/').next().unwrap_or_default().to_owned();
    if names.is_empty() {
        // Not a prefix: an object, or nothing (the caller's "no input").
        match remote.head("") {
            Ok(_) => out.push(Found { path: PathBuf::from(remote.url("")), rel: root_name, bag: None }),
            Err(e) if e.is_not_found() => {}
            Err(e) => return Err(e.into()),
        }
        return Ok(());
    }
    Listing { remote, names }.walk("", &root_name, out, warnings)
}

fn stem(p: &Path) -> String {
    p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
}

/// Find recordings under `inputs` (files, directories recursively, and
/// rosbag2 bag directories), read their scene records, apply the scene
/// map, resolve each scene's topics and group.
pub fn discover(
    inputs: &[PathBuf],
    topics: &TopicSettings,
    map: Option<&SceneMap>,
) -> Result<(Vec<Scene>, Vec<Warning>), PreprocessError> {
    let mut warnings = Vec::new();
    let mut found = Vec::new();
    for (ri, root) in inputs.iter().enumerate() {
        let mut here = Vec::new();
        let location = donkit_storage::Location::from_path(root).map_err(InputError::from)?;
        let root = match &location {
            donkit_storage::Location::Local(p) => p,
            donkit_storage::Location::Remote(_) => root,
        };
        if let donkit_storage::Location::Remote(remote) = &location {
            walk_remote(&remote.url(""), &mut here, &mut warnings)?;
        } else if root.is_dir() {
            walk(root, root, &mut here, &mut warnings)?;
        } else {
            here.push(Found { path: root.clone(), rel: rel_of(root, root), bag: None });
        }
        for mut f in here {
            if inputs.len() > 1 {
                f.rel = format!("{ri}/{}", f.rel);
            }
            found.push(f);
        }
    }
    if found.is_empty() {
        return Err(PreprocessError::NoInput { inputs: inputs.to_vec() });
    }
    let mut used = BTreeSet::new();
    // Scene id → (files, topics with their types, implied kind pending).
    let mut by_scene: BTreeMap<SceneId, Vec<(InputFile, TopicTypes)>> = BTreeMap::new();
    let mut implied: BTreeSet<SceneId> = BTreeSet::new();
    let mut bags: BTreeSet<SceneId> = BTreeSet::new();
    let mut overrides: BTreeMap<SceneId, &SceneMapEntry> = BTreeMap::new();
    for Found { path, rel, bag } in found {
        let f = Recording::open(&path)?;
        let (size, blake3) = hash_input(&path)?;
        let topic_types: BTreeMap<String, String> =
            f.channels().values().map(|c| (c.topic.clone(), crate::msgs::describe(c))).collect();
        let names: Vec<String> = match &bag {
            Some((name, _)) => vec![name.clone(), rel.clone()],
            None => vec![rel.clone(), stem(&path)],
        };
        let entry = map.and_then(|m| m.scenes.iter().find(|e| names.contains(&e.input)));
        if let Some(e) = entry {
            used.insert(e.input.clone());
        }
        let scene_err = |reason: String| InputError::Scene { path: path.clone(), reason };
        let (mut record, has_record) = if let Some(m) = f.metadata(SCENE_RECORD) {
            (SceneRecord::from_map(m).map_err(|e| scene_err(e.to_string()))?, true)
        } else {
            let raw = bag.as_ref().map_or_else(|| stem(&path), |(name, _)| name.clone());
            let id = SceneId::sanitize(&raw).map_err(|e| scene_err(e.to_string()))?;
            let mut r = SceneRecord::new(id, SceneKind::Stills);
            r.part = bag.as_ref().map_or(0, |(_, part)| *part);
            (r, false)
        };
        if let Some(e) = entry {
            if let Some(id) = &e.id {
                record.id = SceneId::parse(id).map_err(|err| scene_err(err.to_string()))?;
            }
            if let Some(r) = &e.role {
                record.role = SceneRole::parse(r).expect("checked when the map was loaded");
            }
            overrides.insert(record.id.clone(), e);
        }
        if !has_record {
            implied.insert(record.id.clone());
        }
        if bag.is_some() {
            bags.insert(record.id.clone());
        }
        by_scene
            .entry(record.id.clone())
            .or_default()
            .push((InputFile { path, rel, size, blake3, record, has_record }, topic_types));
    }
    if let Some(m) = map {
        let unused: Vec<&str> = m.scenes.iter().map(|e| e.input.as_str()).filter(|i| !used.contains(*i)).collect();
        if !unused.is_empty() {
            return Err(PreprocessError::Settings {
                reason: format!(
                    "scene map {}: {} match no input (inputs are named by bag directory, by path as the manifest \
                     lists it, or by file name without .mcap or .bag)",
                    m.path.display(),
                    unused.iter().map(|u| format!("`{u}`")).collect::<Vec<_>>().join(", ")
                ),
            });
        }
    }
    let mut scenes = Vec::new();
    for (id, entries) in by_scene {
        let mut all_topics = TopicTypes::new();
        let mut files = Vec::with_capacity(entries.len());
        for (f, t) in entries {
            all_topics.extend(t);
            files.push(f);
        }
        files.sort_by(|a, b| (a.record.part, &a.rel).cmp(&(b.record.part, &b.rel)));
        let streams = StreamMap::resolve(all_topics.keys().map(String::as_str), topics);
        if !streams.has_color() {
            let listed = if all_topics.is_empty() {
                "no topics at all".to_owned()
            } else {
                all_topics.iter().map(|(t, ty)| format!("{t} ({ty})")).collect::<Vec<_>>().join(", ")
            };
            return Err(
                InputError::NoStreams { path: files[0].path.clone(), scene: id.to_string(), topics: listed }.into()
            );
        }
        let override_kind = overrides.get(&id).and_then(|e| e.kind.as_deref()).and_then(SceneKind::parse);
        if implied.contains(&id) {
            let kind = override_kind.unwrap_or_else(|| streams.implied_kind());
            for f in files.iter_mut().filter(|f| !f.has_record) {
                f.record.kind = kind;
            }
            let message = if bags.contains(&id) {
                format!("rosbag2 bag: scene `{id}` ({}, role {})", kind.as_str(), files[0].record.role.as_str())
            } else {
                format!("no scene record: scene `{id}` ({})", kind.as_str())
            };
            warnings.push(Warning { file: files[0].rel.clone(), message });
        } else if let Some(k) = override_kind {
            for f in &mut files {
                f.record.kind = k;
            }
        }
        for n in &streams.notes {
            warnings.push(Warning { file: files[0].rel.clone(), message: n.clone() });
        }
        // Two inputs without a scene record that imply the same scene and part
        // (two bags both recorded with `-o bag`) must not merge silently.
        for w in files.windows(2) {
            if !w[0].has_record && !w[1].has_record && w[0].record.part == w[1].record.part {
                return Err(InputError::Scene {
                    path: w[1].path.clone(),
                    reason: format!(
                        "scene `{id}` part {} would also come from {}: name the inputs apart with --scenes",
                        w[0].record.part, w[0].rel
                    ),
                }
                .into());
            }
        }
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
        scenes.push(Scene { id, kind, record, files, streams });
    }
    Ok((scenes, warnings))
}
