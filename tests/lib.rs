//! Shared helpers of the integration tests: reading MCAP files back with
//! the `mcap` crate, and running the independent Python readers in the
//! project's venv (created on first use by `.ci/python-env`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The workspace root.
#[must_use]
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ has a parent").to_path_buf()
}

/// The venv's Python: `$DONKIT_PYTHON`, or the one `.ci/python-env` creates.
///
/// # Panics
/// If the venv cannot be created: the interop checks are part of the
/// suite, not optional.
#[must_use]
pub fn python() -> PathBuf {
    if let Ok(p) = std::env::var("DONKIT_PYTHON") {
        return PathBuf::from(p);
    }
    let root = workspace_root();
    let out = Command::new("bash").arg(root.join(".ci/python-env")).output().expect("running .ci/python-env");
    assert!(out.status.success(), ".ci/python-env failed: {}", String::from_utf8_lossy(&out.stderr));
    PathBuf::from(String::from_utf8(out.stdout).expect("utf-8 path").trim())
}

/// Run `tests/python/<script>` with `args` in the venv; returns its stdout
/// parsed as JSON.
///
/// # Panics
/// If the script fails.
#[must_use]
pub fn run_python(script: &str, args: &[&Path]) -> serde_json::Value {
    let out = Command::new(python())
        .arg(workspace_root().join("tests/python").join(script))
        .args(args)
        .output()
        .expect("running python");
    assert!(out.status.success(), "{script} failed ({}):\n{}", out.status, String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("the script prints JSON")
}

/// One message read back.
#[derive(Debug, Clone)]
pub struct ReadMessage {
    /// Topic.
    pub topic: String,
    /// Schema name (empty without schema).
    pub schema: String,
    /// Message encoding of the channel.
    pub encoding: String,
    /// log_time, ns.
    pub log_time: u64,
    /// publish_time, ns.
    pub publish_time: u64,
    /// Bytes.
    pub data: Vec<u8>,
}

/// A whole MCAP file read with the `mcap` crate: messages in file order and
/// metadata records by name.
///
/// # Panics
/// On an unreadable file.
#[must_use]
pub fn read_mcap(path: &Path) -> (Vec<ReadMessage>, BTreeMap<String, BTreeMap<String, String>>) {
    let buf = std::fs::read(path).expect("reading the file");
    let summary = mcap::Summary::read(&buf).expect("summary parses").expect("file has a summary");
    let mut meta = BTreeMap::new();
    for idx in &summary.metadata_indexes {
        let m = mcap::read::metadata(&buf, idx).expect("metadata record");
        meta.insert(m.name, m.metadata);
    }
    let msgs = mcap::MessageStream::new(&buf)
        .expect("message stream")
        .map(|m| {
            let m = m.expect("message decodes");
            ReadMessage {
                topic: m.channel.topic.clone(),
                schema: m.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
                encoding: m.channel.message_encoding.clone(),
                log_time: m.log_time,
                publish_time: m.publish_time,
                data: m.data.into_owned(),
            }
        })
        .collect();
    (msgs, meta)
}

/// The record that follows the header, if it is a metadata record: its name.
///
/// # Panics
/// On an unreadable file.
#[must_use]
pub fn first_record_name(path: &Path) -> Option<String> {
    let buf = std::fs::read(path).expect("reading the file");
    let mut r = mcap::read::LinearReader::new(&buf).expect("linear reader");
    match r.next()?.expect("record") {
        mcap::records::Record::Header(_) => {}
        other => panic!("first record is not the header: {other:?}"),
    }
    match r.next()?.expect("record") {
        mcap::records::Record::Metadata(m) => Some(m.name),
        _ => None,
    }
}

/// Every file under `dir` (relative path → bytes), for byte-identity checks.
///
/// # Panics
/// If the directory cannot be read.
#[must_use]
pub fn all_bytes(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut m = BTreeMap::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("readable directory") {
            let p = e.expect("directory entry").path();
            if p.is_dir() {
                stack.push(p);
            } else {
                m.insert(p.strip_prefix(dir).expect("under dir").to_owned(), std::fs::read(&p).expect("readable file"));
            }
        }
    }
    m
}
