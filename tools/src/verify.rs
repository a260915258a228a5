//! Dataset verification (`verify DATASET`): checks a `preprocess shard`
//! output against its own manifest and the dataset contract
//! (`docs/DATASET_FORMAT.md`). This module owns the checks and the small
//! streaming ustar reader ([`TarReader`]) the tools use to read shards.
//!
//! What is checked: the manifest (parses; every listed file present with its
//! size and blake3; no `*.tmp` leftovers or unlisted files; counts add up),
//! the frame tables and the wids index (keys, shards, sample counts), every
//! sample of every shard (members, frame hash, `meta.json`, `depth.npy`,
//! `corr.npy`, `vfo.npy`, `aug.json`, rendered views), the match and
//! geometric tables when present, and the folds. Shards are read once, one
//! member at a time (hashed while parsed), in parallel over shards; the
//! problems come out in a fixed order for any thread count.

#![allow(
    clippy::case_sensitive_file_extension_comparisons,
    reason = "dataset file names are fixed by the format, lower-case"
)]

use donkit_preprocess::aug::{ViewGeometry, ViewParams};
use donkit_preprocess::dataset::{sample_key, shard_name, Manifest, OutputFile, SceneEntry};
use donkit_preprocess::npy::{parse_npy, parse_npz, Array, Dtype};
use donkit_preprocess::settings::DATASET_FORMAT_VERSION;
use rayon::prelude::*;
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::io::Read;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Tolerance of coordinates against their image bounds, px (float32 rounding).
const RANGE_TOL_PX: f64 = 1e-3;
/// Tolerance of `vfo · (u, v)` against the stored view coordinates, px.
const MAP_TOL_PX: f64 = 0.05;

/// One thing wrong with a dataset.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Problem {
    /// The file, relative to the dataset (`manifest.json`, `shards/x-000000.tar`).
    pub file: String,
    /// What inside the file: a tar member, an array, a field, a fold (may be empty).
    pub item: String,
    /// What is wrong.
    pub what: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.item.is_empty() {
            write!(f, "{}: {}", self.file, self.what)
        } else {
            write!(f, "{}: {}: {}", self.file, self.item, self.what)
        }
    }
}

/// What was looked at.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Checked {
    /// Files hashed.
    pub files: u64,
    /// Bytes hashed.
    pub bytes: u64,
    /// Scenes in the manifest.
    pub scenes: u64,
    /// Shards read.
    pub shards: u64,
    /// Samples read.
    pub samples: u64,
    /// Pairs (`aug.json` entries) checked.
    pub pairs: u64,
    /// Valid correspondence rows checked.
    pub correspondences: u64,
    /// Match and geometric tables checked.
    pub tables: u64,
    /// Folds checked.
    pub folds: u64,
    /// Checks skipped and why (e.g. no folds.json because the dataset has no folds).
    pub skipped: Vec<String>,
}

/// The outcome of [`verify`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Report {
    /// The dataset directory.
    pub dataset: String,
    /// Everything wrong, in a fixed order (manifest, files, shards, tables, folds).
    pub problems: Vec<Problem>,
    /// What was checked.
    pub checked: Checked,
}

impl Report {
    /// True when nothing is wrong.
    #[must_use]
    pub fn is_clean(&self) -> bool {
        self.problems.is_empty()
    }

    /// Process exit status: 0 when clean, 1 when anything is wrong.
    #[must_use]
    pub fn exit_status(&self) -> u8 {
        u8::from(!self.is_clean())
    }

    /// The problems about one file.
    #[must_use]
    pub fn problems_of(&self, file: &str) -> Vec<&Problem> {
        self.problems.iter().filter(|p| p.file == file).collect()
    }

    /// A human-readable summary line.
    #[must_use]
    pub fn summary(&self) -> String {
        let c = &self.checked;
        format!(
            "{}: {} problem(s); checked {} files ({:.1} MB), {} scenes, {} shards, {} samples, {} pairs, \
             {} correspondences, {} tables, {} folds",
            self.dataset,
            self.problems.len(),
            c.files,
            c.bytes as f64 / 1e6,
            c.scenes,
            c.shards,
            c.samples,
            c.pairs,
            c.correspondences,
            c.tables,
            c.folds
        )
    }
}

/// Verification could not start.
#[derive(Debug, Error)]
pub enum VerifyError {
    /// The dataset path is not a directory.
    #[error("{path}: not a dataset directory")]
    NotADirectory {
        /// The path.
        path: PathBuf,
    },
    /// The directory could not be listed.
    #[error("{path}: cannot list: {source}")]
    List {
        /// The directory.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

// ---------------------------------------------------------------------------
// Streaming ustar reading.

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
    #[error("byte {offset}: header checksum {stored} does not match the header bytes ({computed})")]
    Checksum {
        /// Header offset.
        offset: u64,
        /// Stored checksum (None when not octal).
        stored: String,
        /// Computed checksum.
        computed: u32,
    },
    /// A header field that does not parse.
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
        /// Where the stream ended.
        offset: u64,
        /// What was being read.
        reason: String,
    },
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

/// Reads a ustar stream one member at a time (regular files only, header
/// checksums checked, end-of-archive marker required).
pub struct TarReader<R: Read> {
    r: R,
    offset: u64,
    done: bool,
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

fn parse_octal(field: &[u8]) -> Option<u64> {
    let s: Vec<u8> = field.iter().copied().take_while(|&b| b != 0).collect();
    let s = std::str::from_utf8(&s).ok()?.trim();
    if s.is_empty() {
        return None;
    }
    u64::from_str_radix(s, 8).ok()
}

fn cstr(field: &[u8]) -> String {
    let end = field.iter().position(|&b| b == 0).unwrap_or(field.len());
    String::from_utf8_lossy(&field[..end]).into_owned()
}

impl<R: Read> TarReader<R> {
    /// Read members from `r`.
    pub fn new(r: R) -> Self {
        Self { r, offset: 0, done: false }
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
        self.offset += 512;
        if h.iter().all(|&b| b == 0) {
            let mut h2 = [0u8; 512];
            let n2 = read_full(&mut self.r, &mut h2).map_err(|source| TarReadError::Io { offset: at, source })?;
            if n2 < 512 || h2.iter().any(|&b| b != 0) {
                return Err(TarReadError::Truncated {
                    offset: at,
                    reason: "one zero block instead of the two of the end-of-archive marker".into(),
                });
            }
            self.offset += 512;
            return Ok(None);
        }
        let computed: u32 =
            h.iter().enumerate().map(|(i, &b)| if (148..156).contains(&i) { 32 } else { u32::from(b) }).sum();
        let stored = parse_octal(&h[148..156]);
        if stored != Some(u64::from(computed)) {
            return Err(TarReadError::Checksum { offset: at, stored: cstr(&h[148..156]), computed });
        }
        let typeflag = h[156];
        if typeflag != b'0' && typeflag != 0 {
            return Err(TarReadError::Header {
                offset: at,
                reason: format!("member type `{}` is not a regular file (plain ustar only)", typeflag as char),
            });
        }
        let mut name = cstr(&h[..100]);
        let prefix = cstr(&h[345..500]);
        if &h[257..262] == b"ustar" && !prefix.is_empty() {
            name = format!("{prefix}/{name}");
        }
        let size = parse_octal(&h[124..136])
            .ok_or_else(|| TarReadError::Header { offset: at, reason: "size is not octal".into() })?;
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
        let pad = (512 - size % 512) % 512;
        let mut padding = vec![0u8; pad as usize];
        let n =
            read_full(&mut self.r, &mut padding).map_err(|source| TarReadError::Io { offset: self.offset, source })?;
        if n < padding.len() {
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

/// Split a WebDataset member name into (key, suffix) at the first dot.
#[must_use]
pub fn split_member(name: &str) -> Option<(&str, &str)> {
    let base = name.rsplit('/').next().unwrap_or(name);
    let i = base.find('.')?;
    Some((&base[..i], &base[i + 1..]))
}

// ---------------------------------------------------------------------------
// Problem collection.

struct Problems(Vec<Problem>);

impl Problems {
    fn add(&mut self, file: &str, item: impl Into<String>, what: impl Into<String>) {
        self.0.push(Problem { file: file.to_owned(), item: item.into(), what: what.into() });
    }
}

/// The frame table rows the checks need.
#[derive(Debug, Clone)]
struct FrameRow {
    key: String,
    shard: String,
    hash: String,
}

fn read_frames_table(rel: &str, bytes: &[u8], scene: &SceneEntry, sps: usize, pr: &mut Problems) -> Vec<FrameRow> {
    let v: serde_json::Value = match serde_json::from_slice(bytes) {
        Ok(v) => v,
        Err(e) => {
            pr.add(rel, "", format!("not JSON: {e}"));
            return Vec::new();
        }
    };
    if v["scene"].as_str() != Some(scene.id.as_str()) {
        pr.add(rel, "scene", format!("is {} but the file belongs to scene `{}`", v["scene"], scene.id));
    }
    let Some(rows) = v["frames"].as_array() else {
        pr.add(rel, "frames", "missing or not a list");
        return Vec::new();
    };
    if rows.len() as u64 != scene.frames {
        pr.add(
            rel,
            "frames",
            format!("{} rows but the manifest says the scene has {} frames", rows.len(), scene.frames),
        );
    }
    let mut out = Vec::with_capacity(rows.len());
    for (i, r) in rows.iter().enumerate() {
        let item = format!("frames[{i}]");
        if r["frame_index"].as_u64() != Some(i as u64) {
            pr.add(rel, &item, format!("frame_index is {} (frames must be listed in order from 0)", r["frame_index"]));
        }
        let key = r["key"].as_str().unwrap_or_default().to_owned();
        if key != sample_key(&scene.id, i) {
            pr.add(rel, &item, format!("key `{key}`, expected `{}`", sample_key(&scene.id, i)));
        }
        let shard = r["shard"].as_str().unwrap_or_default().to_owned();
        let want = shard_name(&scene.id, i / sps.max(1));
        if shard != want {
            pr.add(rel, &item, format!("shard `{shard}`, expected `{want}` ({sps} samples per shard)"));
        }
        let hash = r["hash"].as_str().unwrap_or_default().to_owned();
        if hash.len() != 64 || !hash.bytes().all(|b| b.is_ascii_hexdigit()) {
            pr.add(rel, &item, format!("hash `{hash}` is not 64 hex digits"));
        }
        out.push(FrameRow { key: sample_key(&scene.id, i), shard, hash });
    }
    out
}

fn walk(dir: &Path, rel: &str, out: &mut Vec<String>) -> Result<(), VerifyError> {
    let entries = std::fs::read_dir(dir).map_err(|source| VerifyError::List { path: dir.to_owned(), source })?;
    let mut names: Vec<(String, bool)> = Vec::new();
    for e in entries {
        let e = e.map_err(|source| VerifyError::List { path: dir.to_owned(), source })?;
        let is_dir = e.file_type().is_ok_and(|t| t.is_dir());
        names.push((e.file_name().to_string_lossy().into_owned(), is_dir));
    }
    names.sort();
    for (name, is_dir) in names {
        let r = if rel.is_empty() { name.clone() } else { format!("{rel}/{name}") };
        if is_dir {
            walk(&dir.join(&name), &r, out)?;
        } else {
            out.push(r);
        }
    }
    Ok(())
}

/// Read a whole (non-shard) file and compare it with its manifest entry.
fn check_whole_file(root: &Path, o: &OutputFile, pr: &mut Problems, c: &mut Checked) -> Option<Vec<u8>> {
    match std::fs::read(root.join(&o.path)) {
        Ok(b) => {
            c.files += 1;
            c.bytes += b.len() as u64;
            compare_hash(&o.path, b.len() as u64, blake3::hash(&b).to_hex().as_str(), o, pr);
            Some(b)
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            pr.add(&o.path, "", "listed in the manifest but missing");
            None
        }
        Err(e) => {
            pr.add(&o.path, "", format!("cannot read: {e}"));
            None
        }
    }
}

fn compare_hash(rel: &str, size: u64, hash: &str, o: &OutputFile, pr: &mut Problems) {
    if size != o.size {
        pr.add(rel, "", format!("size {size} bytes, the manifest says {}", o.size));
    }
    if hash != o.blake3 {
        pr.add(rel, "", format!("blake3 {hash} does not match the manifest's {}", o.blake3));
    }
}

// ---------------------------------------------------------------------------
// Samples.

/// Settings every sample is checked against.
struct SampleRules<'a> {
    scene: &'a str,
    pairs: usize,
    correspondences: usize,
    render_views: bool,
}

#[derive(Default)]
struct SampleAcc {
    key: String,
    suffixes: Vec<String>,
    rgb_dims: Option<(u32, u32)>,
    depth: Option<(Dtype, Vec<usize>)>,
    meta: Option<serde_json::Value>,
    corr: Option<Array>,
    vfo: Option<Array>,
    aug: Option<serde_json::Value>,
    views: BTreeMap<String, (u32, u32)>,
}

/// What a shard pass found, for the scene-level checks.
#[derive(Default)]
struct ShardOutcome {
    problems: Vec<Problem>,
    samples: u64,
    pairs: u64,
    correspondences: u64,
    shortfalls: u64,
    bytes: u64,
    read: bool,
    /// (frame index, width, height) of every sample with a readable meta.json.
    dims: Vec<(usize, u32, u32)>,
}

fn image_dims(bytes: &[u8]) -> Result<(u32, u32), String> {
    image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| e.to_string())?
        .into_dimensions()
        .map_err(|e| e.to_string())
}

/// Check one rgb member against the frame table's hash; returns its size.
fn check_rgb(file: &str, item: &str, bytes: &[u8], want_hash: Option<&str>, pr: &mut Problems) -> Option<(u32, u32)> {
    let dims = match image_dims(bytes) {
        Ok(d) => d,
        Err(e) => {
            pr.add(file, item, format!("not a readable image: {e}"));
            return None;
        }
    };
    let Some(want) = want_hash else { return Some(dims) };
    if blake3::hash(bytes).to_hex().as_str() == want {
        return Some(dims);
    }
    // Raw input is stored as PNG: its hash is over (width, height, rgb8).
    match image::load_from_memory(bytes) {
        Ok(img) => {
            let rgb = img.to_rgb8();
            let mut h = blake3::Hasher::new();
            h.update(&rgb.width().to_le_bytes());
            h.update(&rgb.height().to_le_bytes());
            h.update(rgb.as_raw());
            if h.finalize().to_hex().as_str() != want {
                pr.add(file, item, format!("neither the bytes nor the pixels hash to the frame table's {want}"));
            }
        }
        Err(e) => pr.add(file, item, format!("does not decode: {e}")),
    }
    Some(dims)
}

fn finite_all(v: &serde_json::Value, n: usize) -> bool {
    v.as_array().is_some_and(|a| a.len() == n && a.iter().all(|x| x.as_f64().is_some_and(f64::is_finite)))
}

fn check_meta(
    file: &str,
    acc: &SampleAcc,
    index: usize,
    want_hash: Option<&str>,
    rules: &SampleRules<'_>,
    pr: &mut Problems,
) {
    let item = format!("{}.meta.json", acc.key);
    let Some(m) = &acc.meta else { return };
    if m["scene"].as_str() != Some(rules.scene) {
        pr.add(file, &item, format!("scene is {}, expected `{}`", m["scene"], rules.scene));
    }
    if m["frame_index"].as_u64() != Some(index as u64) {
        pr.add(file, &item, format!("frame_index is {}, the key says {index}", m["frame_index"]));
    }
    if m["key"].as_str() != Some(acc.key.as_str()) {
        pr.add(file, &item, format!("key is {}, the member is `{}`", m["key"], acc.key));
    }
    if let Some(h) = want_hash {
        if m["hash"].as_str() != Some(h) {
            pr.add(file, &item, format!("hash is {}, the frame table says {h}", m["hash"]));
        }
    }
    if !(m["K"].is_null() || finite_all(&m["K"], 9)) {
        pr.add(file, &item, "K is neither null nor 9 finite numbers");
    }
    if !(m["world_from_camera"].is_null() || finite_all(&m["world_from_camera"], 16)) {
        pr.add(file, &item, "world_from_camera is neither null nor 16 finite numbers");
    }
    let (w, h) = (m["width"].as_u64(), m["height"].as_u64());
    let (Some(w), Some(h)) = (w, h) else {
        pr.add(file, &item, "width/height missing");
        return;
    };
    if let Some((rw, rh)) = acc.rgb_dims {
        if (u64::from(rw), u64::from(rh)) != (w, h) {
            pr.add(file, format!("{}.rgb", acc.key), format!("image is {rw}x{rh}, meta.json says {w}x{h}"));
        }
    }
    let unit = m["depth_unit"].as_str();
    let ditem = format!("{}.depth.npy", acc.key);
    match (&acc.depth, unit) {
        (None, None) => {}
        (None, Some(u)) => pr.add(file, &ditem, format!("missing although meta.json says depth_unit `{u}`")),
        (Some(_), None) => pr.add(file, &ditem, "present although meta.json says depth_unit null"),
        (Some((dt, shape)), Some(u)) => {
            let want = match u {
                "mm" => Some(Dtype::U16),
                "m" => Some(Dtype::F32),
                _ => None,
            };
            match want {
                None => pr.add(file, &item, format!("depth_unit `{u}` is not `mm` or `m`")),
                Some(d) if d != *dt => {
                    pr.add(file, &ditem, format!("dtype {} but depth_unit `{u}` needs {}", dt.descr(), d.descr()));
                }
                Some(_) => {}
            }
            if shape.as_slice() != [h as usize, w as usize] {
                pr.add(file, &ditem, format!("shape {shape:?}, the frame is {h}x{w} (H, W)"));
            }
        }
    }
}

fn apply(m: &[f64], u: f64, v: f64) -> (f64, f64) {
    let z = m[6] * u + m[7] * v + m[8];
    ((m[0] * u + m[1] * v + m[2]) / z, (m[3] * u + m[4] * v + m[5]) / z)
}

/// A view's parameters with its output size (W, H).
type SizedView = (ViewParams, [u32; 2]);

/// Pair-level checks; returns (pairs, valid rows, shortfalls).
fn check_pairs(file: &str, acc: &SampleAcc, rules: &SampleRules<'_>, pr: &mut Problems) -> (u64, u64, u64) {
    let key = &acc.key;
    let (p, n) = (rules.pairs, rules.correspondences);
    let Some(meta) = &acc.meta else { return (0, 0, 0) };
    let (Some(w), Some(h)) = (meta["width"].as_u64(), meta["height"].as_u64()) else { return (0, 0, 0) };
    let (w, h) = (w as u32, h as u32);
    // aug.json: P entries with both views' parameters and the count.
    let aitem = format!("{key}.aug.json");
    let mut views: Vec<Option<[SizedView; 2]>> = Vec::new();
    let mut counts: Vec<Option<usize>> = Vec::new();
    if let Some(aug) = &acc.aug {
        match aug.as_array() {
            None => pr.add(file, &aitem, "not a JSON list"),
            Some(list) => {
                if list.len() != p {
                    pr.add(file, &aitem, format!("{} entries, pairs_per_frame is {p}", list.len()));
                }
                for (i, e) in list.iter().enumerate() {
                    let parse = |k: &str| serde_json::from_value::<ViewParams>(e[k].clone());
                    let pv = match (parse("view1"), parse("view2")) {
                        (Ok(a), Ok(b)) => {
                            let (sa, sb) = ([a.crop.size[1], a.crop.size[0]], [b.crop.size[1], b.crop.size[0]]);
                            Some([(a, sa), (b, sb)])
                        }
                        (Err(err), _) | (_, Err(err)) => {
                            pr.add(file, &aitem, format!("pair {i}: view parameters do not parse: {err}"));
                            None
                        }
                    };
                    views.push(pv);
                    let count = e["count"].as_u64().map(|c| c as usize);
                    match count {
                        Some(c) if c <= n => {}
                        Some(c) => pr.add(file, &aitem, format!("pair {i}: count {c} > {n} correspondences")),
                        None => pr.add(file, &aitem, format!("pair {i}: count missing")),
                    }
                    if e["tries"].as_u64().is_none_or(|t| t == 0) {
                        pr.add(file, &aitem, format!("pair {i}: tries missing or 0"));
                    }
                    counts.push(count.filter(|&c| c <= n));
                }
            }
        }
    }
    // Rendered views.
    for (i, pv) in views.iter().enumerate() {
        for (tag, j) in [("a", 0), ("b", 1)] {
            let suffix = format!("v{i}{tag}.png");
            match (acc.views.get(&suffix), pv) {
                (Some(&(vw, vh)), Some(pv)) if [vw, vh] != pv[j].1 => pr.add(
                    file,
                    format!("{key}.{suffix}"),
                    format!("is {vw}x{vh}, aug.json says {}x{}", pv[j].1[0], pv[j].1[1]),
                ),
                (None, _) if rules.render_views => {
                    pr.add(file, format!("{key}.{suffix}"), "missing (the dataset renders views)");
                }
                _ => {}
            }
        }
    }
    // vfo.npy.
    let vitem = format!("{key}.vfo.npy");
    let mut vfo: Option<Vec<f64>> = None;
    if let Some(a) = &acc.vfo {
        if a.dtype != Dtype::F64 || a.shape != [p, 2, 3, 3] {
            pr.add(file, &vitem, format!("{} {:?}, expected <f8 [{p}, 2, 3, 3]", a.dtype.descr(), a.shape));
        } else {
            let m = a.to_f64();
            for i in 0..p {
                for j in 0..2 {
                    let mm = &m[(i * 2 + j) * 9..(i * 2 + j) * 9 + 9];
                    if !mm.iter().all(|x| x.is_finite()) || (mm[8] - 1.0).abs() > 1e-12 {
                        pr.add(file, &vitem, format!("pair {i} view {}: not finite or M[2,2] = {} ≠ 1", j + 1, mm[8]));
                        continue;
                    }
                    if let Some(Some(pv)) = views.get(i) {
                        match ViewGeometry::new(&pv[j].0, w, h) {
                            None => pr.add(file, &aitem, format!("pair {i} view {}: degenerate geometry", j + 1)),
                            Some(g) => {
                                let want: Vec<f64> = g.view_from_orig_idx().iter().flatten().copied().collect();
                                let worst = want
                                    .iter()
                                    .zip(mm)
                                    .map(|(a, b)| (a - b).abs() / (1.0 + a.abs()))
                                    .fold(0.0, f64::max);
                                if worst > 1e-9 {
                                    pr.add(
                                        file,
                                        &vitem,
                                        format!(
                                            "pair {i} view {}: differs from the aug.json parameters by {worst:.3e}",
                                            j + 1
                                        ),
                                    );
                                }
                            }
                        }
                    }
                }
            }
            vfo = Some(m);
        }
    }
    // corr.npy.
    let citem = format!("{key}.corr.npy");
    let (mut valid_rows, mut shortfalls) = (0u64, 0u64);
    if let Some(a) = &acc.corr {
        if a.dtype != Dtype::F32 || a.shape != [p, n, 6] {
            pr.add(file, &citem, format!("{} {:?}, expected <f4 [{p}, {n}, 6]", a.dtype.descr(), a.shape));
        } else {
            let c = a.to_f64();
            for i in 0..p {
                let Some(Some(count)) = counts.get(i).copied() else { continue };
                if count < n {
                    shortfalls += 1;
                }
                let sizes = views.get(i).and_then(Option::as_ref).map(|pv| [pv[0].1, pv[1].1]);
                let mut bad: BTreeMap<&str, (usize, usize)> = BTreeMap::new();
                let mut note = |what: &'static str, row: usize| {
                    bad.entry(what).or_insert((row, 0)).1 += 1;
                };
                for r in 0..n {
                    let row = &c[(i * n + r) * 6..(i * n + r) * 6 + 6];
                    if r >= count {
                        if !row.iter().all(|x| x.is_nan()) {
                            note("rows past count are not NaN", r);
                        }
                        continue;
                    }
                    if !row.iter().all(|x| x.is_finite()) {
                        note("rows within count are not finite", r);
                        continue;
                    }
                    valid_rows += 1;
                    let inside = |u: f64, v: f64, [sw, sh]: [u32; 2]| {
                        u >= -RANGE_TOL_PX
                            && v >= -RANGE_TOL_PX
                            && u <= f64::from(sw) - 1.0 + RANGE_TOL_PX
                            && v <= f64::from(sh) - 1.0 + RANGE_TOL_PX
                    };
                    if !inside(row[4], row[5], [w, h]) {
                        note("original (u, v) outside the original image", r);
                    }
                    if row[0].fract() != 0.0 || row[1].fract() != 0.0 {
                        note("view-1 (u′, v′) not integer", r);
                    }
                    if let Some([s1, s2]) = sizes {
                        if !inside(row[0], row[1], s1) {
                            note("view-1 (u′, v′) outside view 1", r);
                        }
                        if !inside(row[2], row[3], s2) {
                            note("view-2 (u″, v″) outside view 2", r);
                        }
                    }
                    if let Some(m) = &vfo {
                        let (m1, m2) = (&m[i * 18..i * 18 + 9], &m[i * 18 + 9..i * 18 + 18]);
                        let (a1, b1) = apply(m1, row[4], row[5]);
                        let (a2, b2) = apply(m2, row[4], row[5]);
                        if (a1 - row[0]).hypot(b1 - row[1]) > MAP_TOL_PX {
                            note("vfo.npy view 1 does not map (u, v) to (u′, v′)", r);
                        }
                        if (a2 - row[2]).hypot(b2 - row[3]) > MAP_TOL_PX {
                            note("vfo.npy view 2 does not map (u, v) to (u″, v″)", r);
                        }
                    }
                }
                for (what, (first, k)) in bad {
                    pr.add(file, &citem, format!("pair {i}: {what} ({k} row(s), first row {first}; count {count})"));
                }
            }
        }
    }
    (counts.len() as u64, valid_rows, shortfalls)
}

/// Check one finished sample.
fn finish_sample(
    file: &str,
    acc: &SampleAcc,
    rows: &BTreeMap<&str, &FrameRow>,
    rules: &SampleRules<'_>,
    out: &mut ShardOutcome,
    pr: &mut Problems,
) {
    let key = &acc.key;
    let index = key.strip_prefix(rules.scene).and_then(|r| r.strip_prefix('-')).and_then(|r| r.parse::<usize>().ok());
    let Some(index) = index else {
        pr.add(file, key.as_str(), format!("sample key is not `{}-NNNNNN`", rules.scene));
        return;
    };
    let want_hash = rows.get(key.as_str()).map(|r| r.hash.as_str());
    let has = |s: &str| acc.suffixes.iter().any(|x| x == s);
    let rgb = usize::from(has("rgb.png")) + usize::from(has("rgb.jpg"));
    if rgb != 1 {
        pr.add(file, key.as_str(), format!("{rgb} rgb members (exactly one of rgb.png / rgb.jpg expected)"));
    }
    for req in ["meta.json", "corr.npy", "vfo.npy", "aug.json"] {
        if !has(req) {
            pr.add(file, format!("{key}.{req}"), "missing");
        }
    }
    let mut seen = BTreeSet::new();
    for s in &acc.suffixes {
        if !seen.insert(s) {
            pr.add(file, format!("{key}.{s}"), "appears twice in the sample");
        }
    }
    check_meta(file, acc, index, want_hash, rules, pr);
    if let Some(m) = &acc.meta {
        if let (Some(w), Some(h)) = (m["width"].as_u64(), m["height"].as_u64()) {
            out.dims.push((index, w as u32, h as u32));
        }
    }
    let (pairs, rows_ok, shortfalls) = check_pairs(file, acc, rules, pr);
    out.samples += 1;
    out.pairs += pairs;
    out.correspondences += rows_ok;
    out.shortfalls += shortfalls;
}

fn parse_json_member(file: &str, item: &str, data: &[u8], pr: &mut Problems) -> Option<serde_json::Value> {
    match serde_json::from_slice(data) {
        Ok(v) => Some(v),
        Err(e) => {
            pr.add(file, item, format!("not JSON: {e}"));
            None
        }
    }
}

fn parse_npy_member(file: &str, item: &str, data: &[u8], pr: &mut Problems) -> Option<Array> {
    match parse_npy(data) {
        Ok(a) => Some(a),
        Err(e) => {
            pr.add(file, item, e.to_string());
            None
        }
    }
}

/// Read one shard: hash it while parsing, check every sample.
fn check_shard(
    root: &Path,
    entry: Option<&OutputFile>,
    rel: &str,
    expected: &[&FrameRow],
    rules: &SampleRules<'_>,
) -> ShardOutcome {
    let mut out = ShardOutcome::default();
    let mut pr = Problems(Vec::new());
    let f = match std::fs::File::open(root.join(rel)) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            pr.add(rel, "", "missing");
            out.problems = pr.0;
            return out;
        }
        Err(e) => {
            pr.add(rel, "", format!("cannot open: {e}"));
            out.problems = pr.0;
            return out;
        }
    };
    out.read = true;
    let rows: BTreeMap<&str, &FrameRow> = expected.iter().map(|r| (r.key.as_str(), *r)).collect();
    let mut reader = TarReader::new(HashingReader::new(std::io::BufReader::with_capacity(1 << 20, f)));
    let mut keys: Vec<String> = Vec::new();
    let mut acc: Option<SampleAcc> = None;
    let mut finished: BTreeSet<String> = BTreeSet::new();
    for m in &mut reader {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                pr.add(rel, "", e.to_string());
                break;
            }
        };
        let Some((key, suffix)) = split_member(&m.name) else {
            pr.add(rel, &m.name, "member name has no `.` (not `key.suffix`)");
            continue;
        };
        if acc.as_ref().is_none_or(|a| a.key != key) {
            if let Some(a) = acc.take() {
                finish_sample(rel, &a, &rows, rules, &mut out, &mut pr);
                finished.insert(a.key);
            }
            if finished.contains(key) {
                pr.add(rel, key, "members of the sample are not contiguous");
            }
            keys.push(key.to_owned());
            acc = Some(SampleAcc { key: key.to_owned(), ..SampleAcc::default() });
        }
        let a = acc.as_mut().expect("current sample");
        let item = m.name.as_str();
        a.suffixes.push(suffix.to_owned());
        match suffix {
            "rgb.png" | "rgb.jpg" => {
                a.rgb_dims = check_rgb(rel, item, &m.data, rows.get(key).map(|r| r.hash.as_str()), &mut pr);
            }
            "depth.npy" => a.depth = parse_npy_member(rel, item, &m.data, &mut pr).map(|x| (x.dtype, x.shape)),
            "meta.json" => a.meta = parse_json_member(rel, item, &m.data, &mut pr),
            "corr.npy" => a.corr = parse_npy_member(rel, item, &m.data, &mut pr),
            "vfo.npy" => a.vfo = parse_npy_member(rel, item, &m.data, &mut pr),
            "aug.json" => a.aug = parse_json_member(rel, item, &m.data, &mut pr),
            s if s.starts_with('v') && s.ends_with(".png") => match image_dims(&m.data) {
                Ok(d) => {
                    a.views.insert(s.to_owned(), d);
                }
                Err(e) => pr.add(rel, item, format!("not a readable image: {e}")),
            },
            _ => {} // Readers ignore members they do not know.
        }
    }
    if let Some(a) = acc.take() {
        finish_sample(rel, &a, &rows, rules, &mut out, &mut pr);
    }
    let want: Vec<&str> = expected.iter().map(|r| r.key.as_str()).collect();
    if keys.iter().map(String::as_str).collect::<Vec<_>>() != want {
        let have: BTreeSet<&str> = keys.iter().map(String::as_str).collect();
        let missing: Vec<&&str> = want.iter().filter(|k| !have.contains(**k)).collect();
        let extra: Vec<&str> = keys.iter().map(String::as_str).filter(|k| !want.contains(k)).collect();
        pr.add(
            rel,
            "",
            format!(
                "samples differ from the frame table: {} read, {} expected; missing {missing:?}, unexpected {extra:?}",
                keys.len(),
                want.len()
            ),
        );
    }
    match reader.into_inner().finish() {
        Ok((size, hash)) => {
            out.bytes = size;
            if let Some(o) = entry {
                compare_hash(rel, size, &hash, o, &mut pr);
            }
        }
        Err(e) => pr.add(rel, "", format!("read error: {e}")),
    }
    out.problems = pr.0;
    out
}

// ---------------------------------------------------------------------------
// Tables.

/// Which kind of table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TableKind {
    /// `matches/<scene>.npz`.
    Matches,
    /// `geometric/<scene>.npz`.
    Geometric,
}

fn want_array<'a>(
    file: &str,
    arrays: &'a BTreeMap<String, Array>,
    name: &str,
    dtype: Dtype,
    rank: usize,
    pr: &mut Problems,
) -> Option<&'a Array> {
    let Some(a) = arrays.get(name) else {
        pr.add(file, name, "missing");
        return None;
    };
    if a.dtype != dtype || a.shape.len() != rank {
        pr.add(file, name, format!("{} {:?}, expected {} of rank {rank}", a.dtype.descr(), a.shape, dtype.descr()));
        return None;
    }
    Some(a)
}

/// Check a match or geometric table; `dims[i]` is the (width, height) of
/// frame `i` of the scene (None when unknown).
#[must_use]
pub fn check_table(file: &str, bytes: &[u8], kind: TableKind, dims: &[Option<(u32, u32)>]) -> Vec<Problem> {
    let mut pr = Problems(Vec::new());
    let arrays: BTreeMap<String, Array> = match parse_npz(bytes) {
        Ok(v) => v.into_iter().collect(),
        Err(e) => {
            pr.add(file, "", e.to_string());
            return pr.0;
        }
    };
    if arrays.is_empty() {
        pr.add(file, "", "no arrays (not a stored .npz)");
        return pr.0;
    }
    let fa = want_array(file, &arrays, "frame_a", Dtype::I32, 1, &mut pr);
    let fb = want_array(file, &arrays, "frame_b", Dtype::I32, 1, &mut pr);
    let ua = want_array(file, &arrays, "uv_a", Dtype::F32, 3, &mut pr);
    let ub = want_array(file, &arrays, "uv_b", Dtype::F32, 3, &mut pr);
    let (Some(fa), Some(fb), Some(ua), Some(ub)) = (fa, fb, ua, ub) else { return pr.0 };
    let m = fa.shape[0];
    let k = ua.shape[1];
    let mut shapes_ok = true;
    let mut shape = |name: &str, a: &Array, want: &[usize], pr: &mut Problems| {
        if a.shape != want {
            pr.add(file, name, format!("shape {:?}, expected {want:?}", a.shape));
            shapes_ok = false;
        }
    };
    shape("frame_b", fb, &[m], &mut pr);
    shape("uv_a", ua, &[m, k, 2], &mut pr);
    shape("uv_b", ub, &[m, k, 2], &mut pr);
    let extra = match kind {
        TableKind::Matches => {
            let za = want_array(file, &arrays, "z_a", Dtype::F32, 2, &mut pr);
            let zb = want_array(file, &arrays, "z_b", Dtype::F32, 2, &mut pr);
            let valid = want_array(file, &arrays, "valid", Dtype::Bool, 2, &mut pr);
            let motion = want_array(file, &arrays, "motion", Dtype::F64, 2, &mut pr);
            let (Some(za), Some(zb), Some(valid), Some(motion)) = (za, zb, valid, motion) else { return pr.0 };
            shape("z_a", za, &[m, k], &mut pr);
            shape("z_b", zb, &[m, k], &mut pr);
            shape("valid", valid, &[m, k], &mut pr);
            shape("motion", motion, &[m, 3], &mut pr);
            Some((za, zb, valid, motion))
        }
        TableKind::Geometric => None,
    };
    let count = match kind {
        TableKind::Geometric => {
            let Some(c) = want_array(file, &arrays, "count", Dtype::I32, 1, &mut pr) else { return pr.0 };
            shape("count", c, &[m], &mut pr);
            Some(c)
        }
        TableKind::Matches => None,
    };
    if !shapes_ok {
        return pr.0;
    }
    let frames = |a: &Array| a.to_f64().into_iter().map(|x| x as i64).collect::<Vec<i64>>();
    let (fa, fb) = (frames(fa), frames(fb));
    let nframes = dims.len() as i64;
    for (name, f) in [("frame_a", &fa), ("frame_b", &fb)] {
        let bad: Vec<(usize, i64)> = f.iter().copied().enumerate().filter(|(_, x)| !(0..nframes).contains(x)).collect();
        if let Some((row, x)) = bad.first() {
            pr.add(
                file,
                name,
                format!("{} index(es) outside the scene's {nframes} frames (row {row}: {x})", bad.len()),
            );
        }
    }
    let (ua, ub) = (ua.to_f64(), ub.to_f64());
    let size_of = |f: i64| usize::try_from(f).ok().and_then(|i| dims.get(i).copied().flatten());
    let inside = |u: f64, v: f64, (w, h): (u32, u32)| {
        u >= -RANGE_TOL_PX
            && v >= -RANGE_TOL_PX
            && u <= f64::from(w) - 1.0 + RANGE_TOL_PX
            && v <= f64::from(h) - 1.0 + RANGE_TOL_PX
    };
    let mut bad: BTreeMap<String, (usize, usize, usize)> = BTreeMap::new();
    let mut note = |what: &str, row: usize, col: usize| {
        bad.entry(what.to_owned()).or_insert((row, col, 0)).2 += 1;
    };
    let counts: Option<Vec<f64>> = count.map(Array::to_f64);
    let (valid, za, zb, motion) = match &extra {
        Some((za, zb, v, mo)) => (Some(v.to_f64()), Some(za.to_f64()), Some(zb.to_f64()), Some(mo.to_f64())),
        None => (None, None, None, None),
    };
    for row in 0..m {
        let (sa, sb) = (size_of(fa[row]), size_of(fb[row]));
        let c = match &counts {
            Some(cs) => {
                let c = cs[row];
                if !(0.0..=k as f64).contains(&c) {
                    note(&format!("count outside [0, {k}]"), row, 0);
                    continue;
                }
                c as usize
            }
            None => k,
        };
        if let Some(mo) = &motion {
            if !mo[row * 3..row * 3 + 3].iter().all(|x| x.is_finite()) {
                note("motion not finite", row, 0);
            }
        }
        for j in 0..k {
            let i2 = (row * k + j) * 2;
            let (a, b) = ([ua[i2], ua[i2 + 1]], [ub[i2], ub[i2 + 1]]);
            if j >= c {
                if !(a.iter().chain(&b).all(|x| x.is_nan())) {
                    note("uv rows past count are not NaN", row, j);
                }
                continue;
            }
            let is_valid = valid.as_ref().is_none_or(|v| v[row * k + j] != 0.0);
            if kind == TableKind::Matches {
                // uv_a is a keypoint of A (integer pixel), or NaN where there is none.
                if !(a[0].is_nan() && a[1].is_nan()) {
                    if a[0].fract() != 0.0 || a[1].fract() != 0.0 {
                        note("uv_a not integer-valued", row, j);
                    }
                    if let Some(s) = sa {
                        if !inside(a[0], a[1], s) {
                            note("uv_a outside image A", row, j);
                        }
                    }
                } else if is_valid {
                    note("uv_a NaN where valid", row, j);
                }
                if !is_valid {
                    continue;
                }
                let (z1, z2) = (za.as_ref().expect("matches")[row * k + j], zb.as_ref().expect("matches")[row * k + j]);
                if !(z1.is_finite() && z1 > 0.0 && z2.is_finite() && z2 > 0.0) {
                    note("z_a/z_b not finite and positive where valid", row, j);
                }
            } else if !(a[0].is_finite() && a[1].is_finite()) {
                note("uv_a not finite within count", row, j);
            } else if let Some(s) = sa {
                if !inside(a[0], a[1], s) {
                    note("uv_a outside image A", row, j);
                }
            }
            if !(b[0].is_finite() && b[1].is_finite()) {
                note("uv_b not finite where valid", row, j);
            } else if let Some(s) = sb {
                if !inside(b[0], b[1], s) {
                    note("uv_b outside image B", row, j);
                }
            }
        }
    }
    for (what, (row, col, n)) in bad {
        let arr = if what.starts_with("uv_a") {
            "uv_a"
        } else if what.starts_with("uv_b") || what.starts_with("uv rows") {
            "uv_b"
        } else if what.starts_with('z') {
            "z_a"
        } else if what.starts_with("motion") {
            "motion"
        } else {
            "count"
        };
        pr.add(file, arr, format!("{what}: {n} entr(y/ies), first at row {row}, keypoint {col}"));
    }
    pr.0
}

// ---------------------------------------------------------------------------
// Folds.

fn str_list(v: &serde_json::Value) -> Option<Vec<String>> {
    v.as_array()?.iter().map(|x| x.as_str().map(str::to_owned)).collect()
}

fn check_folds(bytes: &[u8], m: &Manifest, listed: &BTreeSet<&str>, pr: &mut Problems, c: &mut Checked) {
    let file = "folds.json";
    let v: serde_json::Value = match serde_json::from_slice(bytes) {
        Ok(v) => v,
        Err(e) => {
            pr.add(file, "", format!("not JSON: {e}"));
            return;
        }
    };
    let k = v["k"].as_u64();
    if k != m.settings.folds.map(u64::from) {
        pr.add(file, "k", format!("is {}, the settings say {:?}", v["k"], m.settings.folds));
    }
    let Some(folds) = v["folds"].as_array() else {
        pr.add(file, "folds", "missing or not a list");
        return;
    };
    if let Some(k) = k {
        if folds.len() as u64 != k {
            pr.add(file, "folds", format!("{} folds, k is {k}", folds.len()));
        }
    }
    let fold_scenes: BTreeSet<&str> = m.scenes.iter().filter(|s| s.role == "fold").map(|s| s.id.as_str()).collect();
    let by_id: BTreeMap<&str, &SceneEntry> = m.scenes.iter().map(|s| (s.id.as_str(), s)).collect();
    let mut tested: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for (fi, f) in folds.iter().enumerate() {
        c.folds += 1;
        let item = format!("fold {}", f["fold"].as_u64().map_or_else(|| fi.to_string(), |x| x.to_string()));
        if f["fold"].as_u64() != Some(fi as u64) {
            pr.add(file, &item, format!("fold number {} at position {fi}", f["fold"]));
        }
        let mut roles: BTreeMap<&str, Vec<String>> = BTreeMap::new();
        for role in ["train", "val", "test"] {
            match str_list(&f[role]) {
                Some(l) => {
                    roles.insert(role, l);
                }
                None => pr.add(file, &item, format!("`{role}` missing or not a list of scene ids")),
            }
        }
        let mut role_of: BTreeMap<&str, &str> = BTreeMap::new();
        for (role, ids) in &roles {
            for id in ids {
                if let Some(prev) = role_of.insert(id.as_str(), role) {
                    if prev == *role {
                        pr.add(file, &item, format!("scene `{id}` listed twice in `{role}`"));
                    } else {
                        pr.add(file, &item, format!("scene `{id}` in two roles: `{prev}` and `{role}`"));
                    }
                }
                match by_id.get(id.as_str()) {
                    None => pr.add(file, &item, format!("`{role}` names scene `{id}`, which is not in the manifest")),
                    Some(s) if s.role != "fold" => pr.add(
                        file,
                        &item,
                        format!(
                            "`{role}` names scene `{id}` whose role is `{}` (only role `fold` scenes are split)",
                            s.role
                        ),
                    ),
                    Some(_) => {}
                }
                if *role == "test" {
                    tested.entry(id.clone()).or_default().push(fi as u64);
                }
            }
        }
        for id in &fold_scenes {
            if !role_of.contains_key(id) {
                pr.add(file, &item, format!("scene `{id}` (role `fold`) is in no role of this fold"));
            }
        }
        for (role, ids) in &roles {
            if ids.is_empty() {
                pr.add(file, &item, format!("`{role}` is empty"));
            }
        }
        // Shards per role: exactly the shards of the role's scenes, all in the manifest.
        for (role, ids) in &roles {
            let want: BTreeSet<&str> = ids
                .iter()
                .filter_map(|id| by_id.get(id.as_str()))
                .flat_map(|s| s.shards.iter().map(String::as_str))
                .collect();
            match str_list(&f["shards"][role]) {
                None => pr.add(file, &item, format!("shards.{role} missing or not a list")),
                Some(have) => {
                    for s in &have {
                        if !listed.contains(s.as_str()) {
                            pr.add(file, &item, format!("shards.{role} lists `{s}`, which is not in the manifest"));
                        } else if !want.contains(s.as_str()) {
                            pr.add(
                                file,
                                &item,
                                format!("shards.{role} lists `{s}`, which is not a shard of a {role} scene"),
                            );
                        }
                    }
                    let have: BTreeSet<&str> = have.iter().map(String::as_str).collect();
                    for s in want.difference(&have) {
                        pr.add(file, &item, format!("shards.{role} lacks `{s}`"));
                    }
                }
            }
            if f.get("matches").is_some() {
                match str_list(&f["matches"][role]) {
                    None => pr.add(file, &item, format!("matches.{role} missing or not a list")),
                    Some(have) => {
                        for t in &have {
                            let scene = t.rsplit('/').next().and_then(|n| n.strip_suffix(".npz"));
                            if !listed.contains(t.as_str()) {
                                pr.add(
                                    file,
                                    &item,
                                    format!("matches.{role} lists `{t}`, which is not in the manifest"),
                                );
                            } else if scene.is_none_or(|s| !ids.iter().any(|i| i == s)) {
                                pr.add(
                                    file,
                                    &item,
                                    format!("matches.{role} lists `{t}`, which is not a table of a {role} scene"),
                                );
                            }
                        }
                    }
                }
            }
        }
    }
    for id in &fold_scenes {
        match tested.get(*id).map(Vec::len) {
            Some(1) => {}
            None => pr.add(file, "", format!("scene `{id}` is the test scene of no fold")),
            Some(_) => {
                pr.add(file, "", format!("scene `{id}` is tested in folds {:?} (exactly once expected)", tested[*id]));
            }
        }
    }
}

// ---------------------------------------------------------------------------
// The whole dataset.

fn check_counts(m: &Manifest, pr: &mut Problems) {
    let file = "manifest.json";
    let sum = |f: &dyn Fn(&SceneEntry) -> u64| m.scenes.iter().map(f).sum::<u64>();
    let shard_files =
        m.outputs.iter().filter(|o| o.path.starts_with("shards/") && o.path.ends_with(".tar")).count() as u64;
    let expect: [(&str, u64); 8] = [
        ("scenes", m.scenes.len() as u64),
        ("frames", sum(&|s| s.frames)),
        ("pairs", sum(&|s| s.pairs)),
        ("shards", sum(&|s| s.shards.len() as u64)),
        ("duplicates_within_scenes", sum(&|s| s.duplicates)),
        ("shortfalls", sum(&|s| s.shortfalls)),
        ("frames_without_pose", sum(&|s| s.no_pose.values().sum())),
        ("duplicates_across_scenes", m.cross_scene_duplicates.len() as u64),
    ];
    for (k, want) in expect {
        match m.counts.get(k) {
            Some(&v) if v != want => {
                pr.add(file, format!("counts.{k}"), format!("is {v}, the scenes add up to {want}"));
            }
            None => pr.add(file, format!("counts.{k}"), "missing"),
            _ => {}
        }
    }
    if m.counts.get("shards").is_some_and(|&v| v != shard_files) {
        pr.add(
            file,
            "counts.shards",
            format!("is {}, the manifest lists {shard_files} shard files", m.counts["shards"]),
        );
    }
    if m.format != "donkit-dataset" {
        pr.add(file, "format", format!("is `{}`, expected `donkit-dataset`", m.format));
    }
    if m.format_version != DATASET_FORMAT_VERSION {
        pr.add(
            file,
            "format_version",
            format!("is {}, this tool reads version {DATASET_FORMAT_VERSION}", m.format_version),
        );
    }
    if m.seed != m.settings.seed {
        pr.add(file, "seed", format!("is {}, the settings say {}", m.seed, m.settings.seed));
    }
    let sps = m.settings.samples_per_shard.max(1) as u64;
    let mut ids = BTreeSet::new();
    for s in &m.scenes {
        let item = format!("scenes.{}", s.id);
        if !ids.insert(s.id.as_str()) {
            pr.add(file, &item, "scene listed twice");
        }
        if s.pairs != s.frames * u64::from(m.pairs_per_frame) {
            pr.add(
                file,
                &item,
                format!("{} pairs, {} frames × {} pairs per frame", s.pairs, s.frames, m.pairs_per_frame),
            );
        }
        let want: Vec<String> = (0..s.frames.div_ceil(sps) as usize).map(|i| shard_name(&s.id, i)).collect();
        if s.shards != want {
            pr.add(file, &item, format!("shards {:?}, expected {want:?} for {} frames", s.shards, s.frames));
        }
        for sh in &s.shards {
            if !s.outputs.iter().any(|o| &o.path == sh) {
                pr.add(file, &item, format!("shard `{sh}` is not among the scene's outputs"));
            }
        }
        for o in &s.outputs {
            if !m.outputs.contains(o) {
                pr.add(
                    file,
                    &item,
                    format!("output `{}` differs from (or is missing in) the top-level outputs", o.path),
                );
            }
        }
    }
}

/// Verify the dataset at `root`.
pub fn verify(root: &Path) -> Result<Report, VerifyError> {
    if !root.is_dir() {
        return Err(VerifyError::NotADirectory { path: root.to_owned() });
    }
    let mut pr = Problems(Vec::new());
    let mut checked = Checked::default();
    let report =
        |pr: Problems, checked: Checked| Report { dataset: root.display().to_string(), problems: pr.0, checked };
    let mut files = Vec::new();
    walk(root, "", &mut files)?;
    for f in files.iter().filter(|f| f.ends_with(".tmp")) {
        pr.add(f, "", "temporary file left over (an interrupted write)");
    }
    let bytes = match std::fs::read(root.join("manifest.json")) {
        Ok(b) => b,
        Err(e) => {
            pr.add("manifest.json", "", format!("cannot read: {e} (an unfinished or foreign directory)"));
            return Ok(report(pr, checked));
        }
    };
    let m: Manifest = match serde_json::from_slice(&bytes) {
        Ok(m) => m,
        Err(e) => {
            pr.add("manifest.json", "", format!("does not parse: {e}"));
            return Ok(report(pr, checked));
        }
    };
    checked.scenes = m.scenes.len() as u64;
    check_counts(&m, &mut pr);
    let outputs: BTreeMap<&str, &OutputFile> = m.outputs.iter().map(|o| (o.path.as_str(), o)).collect();
    if outputs.len() != m.outputs.len() {
        pr.add("manifest.json", "outputs", "a path is listed twice");
    }
    let listed: BTreeSet<&str> = outputs.keys().copied().collect();
    // Where a reader globs (shards/*.tar, frames/*.json, tables), an unlisted file is a hazard.
    let read_dirs = ["shards/", "frames/", "geometric/", "matches/"];
    for f in &files {
        let visible = f == "folds.json" || read_dirs.iter().any(|d| f.starts_with(d));
        if visible && !f.ends_with(".tmp") && !listed.contains(f.as_str()) {
            pr.add(f, "", "not listed in the manifest (readers must not see it)");
        }
    }
    // Small files: hashed whole.
    let mut small: BTreeMap<&str, Vec<u8>> = BTreeMap::new();
    for o in m.outputs.iter().filter(|o| !o.path.ends_with(".tar")) {
        if let Some(b) = check_whole_file(root, o, &mut pr, &mut checked) {
            small.insert(o.path.as_str(), b);
        }
    }
    // Frame tables.
    let sps = m.settings.samples_per_shard;
    let mut tables: BTreeMap<&str, Vec<FrameRow>> = BTreeMap::new();
    for s in &m.scenes {
        let rel = format!("frames/{}.json", s.id);
        let rows = if let Some(b) = small.get(rel.as_str()) {
            read_frames_table(&rel, b, s, sps, &mut pr)
        } else {
            if !listed.contains(rel.as_str()) {
                pr.add(&rel, "", "frame table not listed in the manifest");
            }
            Vec::new()
        };
        tables.insert(s.id.as_str(), rows);
    }
    // The wids index.
    let shard_outputs: Vec<&OutputFile> = m.outputs.iter().filter(|o| o.path.ends_with(".tar")).collect();
    let per_shard: BTreeMap<&str, u64> = tables.values().flatten().fold(BTreeMap::new(), |mut acc, r| {
        *acc.entry(r.shard.as_str()).or_default() += 1;
        acc
    });
    let mut index_n: BTreeMap<String, u64> = BTreeMap::new();
    match small.get("shards/index.json") {
        None if !listed.contains("shards/index.json") => pr.add("shards/index.json", "", "not listed in the manifest"),
        None => {}
        Some(b) => match serde_json::from_slice::<serde_json::Value>(b) {
            Err(e) => pr.add("shards/index.json", "", format!("not JSON: {e}")),
            Ok(v) => {
                let file = "shards/index.json";
                if v["__kind__"] != "wids-shard-index-v1" || v["wids_version"] != 1 {
                    pr.add(file, "", "not a wids-shard-index-v1 with wids_version 1");
                }
                for (i, e) in v["shardlist"].as_array().map(Vec::as_slice).unwrap_or_default().iter().enumerate() {
                    let url = e["url"].as_str().unwrap_or_default();
                    let rel = format!("shards/{url}");
                    let item = format!("shardlist[{i}] ({url})");
                    let Some(o) = outputs.get(rel.as_str()) else {
                        pr.add(file, &item, "names a shard that is not in the manifest");
                        continue;
                    };
                    if e["filesize"].as_u64() != Some(o.size) {
                        pr.add(file, &item, format!("filesize {}, the manifest says {}", e["filesize"], o.size));
                    }
                    let n = e["nsamples"].as_u64().unwrap_or(u64::MAX);
                    let want = per_shard.get(rel.as_str()).copied().unwrap_or(0);
                    if n != want {
                        pr.add(
                            file,
                            &item,
                            format!("nsamples {}, the frame table puts {want} samples in it", e["nsamples"]),
                        );
                    }
                    if index_n.insert(rel, n).is_some() {
                        pr.add(file, &item, "shard listed twice");
                    }
                }
                for o in &shard_outputs {
                    if !index_n.contains_key(&o.path) {
                        pr.add(file, "shardlist", format!("lacks `{}`", o.path));
                    }
                }
            }
        },
    }
    // Shards, in parallel.
    let mut jobs: Vec<(&SceneEntry, &str)> = Vec::new();
    for s in &m.scenes {
        for sh in &s.shards {
            jobs.push((s, sh.as_str()));
        }
    }
    for o in &shard_outputs {
        if !jobs.iter().any(|(_, rel)| *rel == o.path) {
            pr.add(&o.path, "", "listed in the manifest's outputs but a shard of no scene (not read)");
        }
    }
    let outcomes: Vec<ShardOutcome> = jobs
        .par_iter()
        .map(|(s, rel)| {
            let expected: Vec<&FrameRow> = tables[s.id.as_str()].iter().filter(|r| r.shard == *rel).collect();
            let rules = SampleRules {
                scene: &s.id,
                pairs: m.pairs_per_frame as usize,
                correspondences: m.settings.correspondences,
                render_views: m.settings.render_views,
            };
            if !listed.contains(rel) {
                let mut o = ShardOutcome::default();
                o.problems.push(Problem {
                    file: (*rel).to_owned(),
                    item: String::new(),
                    what: "shard of a scene not in the manifest's outputs".into(),
                });
                return o;
            }
            check_shard(root, outputs.get(rel).copied(), rel, &expected, &rules)
        })
        .collect();
    let mut dims: BTreeMap<&str, Vec<Option<(u32, u32)>>> =
        m.scenes.iter().map(|s| (s.id.as_str(), vec![None; s.frames as usize])).collect();
    let mut scene_shortfalls: BTreeMap<&str, (u64, bool)> = BTreeMap::new();
    for ((s, rel), o) in jobs.iter().zip(outcomes) {
        pr.0.extend(o.problems);
        if o.read {
            checked.files += 1;
            checked.shards += 1;
            checked.bytes += o.bytes;
        }
        checked.samples += o.samples;
        checked.pairs += o.pairs;
        checked.correspondences += o.correspondences;
        if let Some(&n) = index_n.get(*rel) {
            if o.read && o.samples != n {
                pr.add("shards/index.json", *rel, format!("nsamples {n}, the tar holds {} samples", o.samples));
            }
        }
        let e = scene_shortfalls.entry(s.id.as_str()).or_insert((0, true));
        e.0 += o.shortfalls;
        e.1 &= o.read;
        let d = dims.get_mut(s.id.as_str()).expect("scene");
        for (i, w, h) in o.dims {
            if let Some(slot) = d.get_mut(i) {
                *slot = Some((w, h));
            }
        }
    }
    for s in &m.scenes {
        if let Some(&(n, complete)) = scene_shortfalls.get(s.id.as_str()) {
            if complete && n != s.shortfalls {
                pr.add(
                    "manifest.json",
                    format!("scenes.{}", s.id),
                    format!("shortfalls {}, the shards hold {n}", s.shortfalls),
                );
            }
        }
    }
    // Tables.
    let mut table_rows: BTreeMap<&str, u64> = BTreeMap::new();
    for s in &m.scenes {
        for (dir, kind) in [("matches", TableKind::Matches), ("geometric", TableKind::Geometric)] {
            let rel = format!("{dir}/{}.npz", s.id);
            match small.get(rel.as_str()) {
                Some(b) => {
                    checked.tables += 1;
                    pr.0.extend(check_table(&rel, b, kind, &dims[s.id.as_str()]));
                    let rows = parse_npz(b).ok().and_then(|v| {
                        v.into_iter().find(|(n, _)| n == "frame_a").and_then(|(_, a)| a.shape.first().copied())
                    });
                    *table_rows.entry(dir).or_default() += rows.unwrap_or(0) as u64;
                }
                None if !listed.contains(rel.as_str()) && s.kind == "sequence" => {
                    checked.skipped.push(format!("{rel}: not in the dataset"));
                }
                None => {}
            }
        }
    }
    for (dir, key) in [("geometric", "geometric_pairs"), ("matches", "match_pairs")] {
        if let (Some(&n), Some(&rows)) = (m.counts.get(key), table_rows.get(dir)) {
            if n != rows {
                pr.add("manifest.json", format!("counts.{key}"), format!("is {n}, the {dir} tables hold {rows} rows"));
            }
        }
    }
    // Folds.
    match (m.settings.folds, small.get("folds.json")) {
        (_, Some(b)) => check_folds(b, &m, &listed, &mut pr, &mut checked),
        (Some(k), None) => {
            if !listed.contains("folds.json") {
                pr.add("folds.json", "", format!("not in the manifest although the settings ask for {k} folds"));
            }
        }
        (None, None) => checked.skipped.push("folds.json: the dataset has no folds".into()),
    }
    Ok(report(pr, checked))
}

#[cfg(test)]
mod tests {
    use super::*;
    use donkit_preprocess::npy::to_npz;

    #[test]
    fn tar_reader_reads_what_the_writer_wrote_and_catches_damage() {
        let mut t = Vec::new();
        donkit_preprocess::tar::append(&mut t, "a-000000.meta.json", b"{}").unwrap();
        donkit_preprocess::tar::append(&mut t, "a-000000.corr.npy", &[7u8; 700]).unwrap();
        donkit_preprocess::tar::finish(&mut t).unwrap();
        let ms: Vec<TarMember> = TarReader::new(&t[..]).collect::<Result<_, _>>().unwrap();
        assert_eq!(ms.len(), 2);
        assert_eq!((ms[1].name.as_str(), ms[1].offset, ms[1].data.len()), ("a-000000.corr.npy", 1024, 700));
        assert_eq!(split_member(&ms[1].name), Some(("a-000000", "corr.npy")));
        // A flipped header byte fails the checksum; a cut stream is truncated.
        let mut bad = t.clone();
        bad[1024 + 3] ^= 1;
        let e = TarReader::new(&bad[..]).find_map(Result::err).unwrap();
        assert!(matches!(e, TarReadError::Checksum { offset: 1024, .. }), "{e}");
        let e = TarReader::new(&t[..1024 + 512 + 100]).find_map(Result::err).unwrap();
        assert!(matches!(e, TarReadError::Truncated { .. }), "{e}");
        let e = TarReader::new(&t[..t.len() - 1024]).find_map(Result::err).unwrap();
        assert!(e.to_string().contains("end-of-archive"), "{e}");
    }

    fn geometric(uv_b_row0: [f32; 2], count0: i32) -> Vec<u8> {
        let fa = Array::i32(&[2], &[0, 1]);
        let fb = Array::i32(&[2], &[1, 2]);
        let nan = f32::NAN;
        let ua = Array::f32(&[2, 2, 2], &[1.0, 2.0, 3.5, 4.0, 5.0, 6.0, nan, nan]);
        let ub = Array::f32(&[2, 2, 2], &[uv_b_row0[0], uv_b_row0[1], 9.0, 7.0, 1.0, 1.0, nan, nan]);
        let count = Array::i32(&[2], &[count0, 1]);
        to_npz(&[("frame_a", &fa), ("frame_b", &fb), ("uv_a", &ua), ("uv_b", &ub), ("count", &count)])
    }

    #[test]
    fn geometric_table_checks_ranges_counts_and_frames() {
        let dims = vec![Some((10, 8)); 3];
        assert_eq!(check_table("g.npz", &geometric([2.0, 3.0], 2), TableKind::Geometric, &dims), []);
        // Outside B (height 8 → v ≤ 7).
        let p = check_table("g.npz", &geometric([2.0, 7.5], 2), TableKind::Geometric, &dims);
        assert_eq!(p.len(), 1, "{p:?}");
        assert_eq!(p[0].item, "uv_b");
        assert!(p[0].what.contains("outside image B"), "{}", p[0]);
        // Count 1 leaves a finite row past the count.
        let p = check_table("g.npz", &geometric([2.0, 3.0], 1), TableKind::Geometric, &dims);
        assert!(p.iter().any(|x| x.what.contains("past count")), "{p:?}");
        // Frame index 2 does not exist in a scene of 2 frames.
        let p = check_table("g.npz", &geometric([2.0, 3.0], 2), TableKind::Geometric, &dims[..2]);
        assert!(p.iter().any(|x| x.item == "frame_b" && x.what.contains("outside")), "{p:?}");
    }

    #[test]
    fn match_table_checks_dtypes_shapes_and_validity() {
        let m = 1;
        let fa = Array::i32(&[m], &[0]);
        let fb = Array::i32(&[m], &[1]);
        let ua = Array::f32(&[m, 2, 2], &[1.0, 2.0, 3.0, 4.0]);
        let ub = Array::f32(&[m, 2, 2], &[1.5, 2.5, f32::NAN, f32::NAN]);
        let za = Array::f32(&[m, 2], &[0.5, 0.6]);
        let zb = Array::f32(&[m, 2], &[0.5, f32::NAN]);
        let valid = Array::bool(&[m, 2], &[true, false]);
        let motion = Array::f64(&[m, 3], &[10.0, 2.0, 1.1]);
        let dims = vec![Some((10, 8)); 2];
        let ok = to_npz(&[
            ("frame_a", &fa),
            ("frame_b", &fb),
            ("uv_a", &ua),
            ("uv_b", &ub),
            ("z_a", &za),
            ("z_b", &zb),
            ("valid", &valid),
            ("motion", &motion),
        ]);
        assert_eq!(check_table("m.npz", &ok, TableKind::Matches, &dims), []);
        // valid stored as float: a dtype problem naming the array.
        let wrong = Array::f32(&[m, 2], &[1.0, 0.0]);
        let bad = to_npz(&[
            ("frame_a", &fa),
            ("frame_b", &fb),
            ("uv_a", &ua),
            ("uv_b", &ub),
            ("z_a", &za),
            ("z_b", &zb),
            ("valid", &wrong),
            ("motion", &motion),
        ]);
        let p = check_table("m.npz", &bad, TableKind::Matches, &dims);
        assert_eq!((p.len(), p[0].item.as_str()), (1, "valid"), "{p:?}");
        // Marking the second keypoint valid exposes its NaN match.
        let all = Array::bool(&[m, 2], &[true, true]);
        let bad = to_npz(&[
            ("frame_a", &fa),
            ("frame_b", &fb),
            ("uv_a", &ua),
            ("uv_b", &ub),
            ("z_a", &za),
            ("z_b", &zb),
            ("valid", &all),
            ("motion", &motion),
        ]);
        let p = check_table("m.npz", &bad, TableKind::Matches, &dims);
        assert!(p.iter().any(|x| x.what.contains("uv_b not finite")), "{p:?}");
    }
}
