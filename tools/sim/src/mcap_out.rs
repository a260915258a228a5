//! Writing simulated scenes as MCAP files in the recording conventions:
//! `scene` record right after the header, Foxglove protobuf channels,
//! chunked and compressed with summary, indexes and CRCs, written under a
//! temporary name and renamed when finished.

use crate::cell::{Payload, SimMessage, SimScene};
use donkit_schemas::meta::{PARTIAL_SUFFIX, RECORDER_RECORD, SCENE_RECORD};
use donkit_schemas::msg::{MessageKind, MCAP_JSON, MCAP_PROTOBUF};
use std::collections::{BTreeMap, HashMap};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Writing a scene failed.
#[derive(Debug, Error)]
pub enum WriteError {
    /// File system error.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// MCAP writer error.
    #[error("{path}: MCAP: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The error.
        source: mcap::McapError,
    },
}

/// Options of the MCAP writer.
#[derive(Debug, Clone, Copy)]
pub struct McapOptions {
    /// Chunk compression.
    pub compression: Option<mcap::Compression>,
    /// Target uncompressed chunk size, bytes.
    pub chunk_size: u64,
}

impl Default for McapOptions {
    fn default() -> Self {
        Self { compression: Some(mcap::Compression::Zstd), chunk_size: 4 << 20 }
    }
}

/// Counts of a written file.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct WriteSummary {
    /// Messages per topic.
    pub messages: BTreeMap<String, u64>,
    /// Bytes of the finished file.
    pub bytes: u64,
}

/// A streaming MCAP writer that registers Foxglove schemas and channels on
/// first use.
pub struct ConventionWriter<W: Write + std::io::Seek> {
    writer: mcap::Writer<W>,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, (u16, u32)>,
    /// Messages per topic so far.
    pub counts: BTreeMap<String, u64>,
}

impl<W: Write + std::io::Seek> ConventionWriter<W> {
    /// Start a file: header, then the `scene` record.
    pub fn new(w: W, opts: McapOptions, library: &str, scene: &BTreeMap<String, String>) -> mcap::McapResult<Self> {
        let mut writer = mcap::WriteOptions::new()
            .compression(opts.compression)
            .chunk_size(Some(opts.chunk_size))
            .profile("")
            .library(library)
            .create(w)?;
        writer.write_metadata(&mcap::records::Metadata { name: SCENE_RECORD.into(), metadata: scene.clone() })?;
        Ok(Self { writer, schemas: HashMap::new(), channels: HashMap::new(), counts: BTreeMap::new() })
    }

    fn channel(&mut self, topic: &str, payload: Payload) -> mcap::McapResult<u16> {
        if let Some((id, _)) = self.channels.get(topic) {
            return Ok(*id);
        }
        let (schema_id, enc) = match payload {
            Payload::Protobuf(kind) => (self.schema(kind)?, MCAP_PROTOBUF),
            Payload::Json => (0, MCAP_JSON),
        };
        let id = self.writer.add_channel(schema_id, topic, enc, &BTreeMap::new())?;
        self.channels.insert(topic.to_owned(), (id, 0));
        Ok(id)
    }

    fn schema(&mut self, kind: MessageKind) -> mcap::McapResult<u16> {
        if let Some(id) = self.schemas.get(kind.schema_name()) {
            return Ok(*id);
        }
        let s = kind.schema();
        let id = self.writer.add_schema(s.name, s.encoding, &s.data)?;
        self.schemas.insert(s.name, id);
        Ok(id)
    }

    /// Write one message.
    pub fn write(&mut self, m: &SimMessage, log_time_ns: u64) -> mcap::McapResult<()> {
        let channel_id = self.channel(&m.topic, m.payload)?;
        let entry = self.channels.get_mut(&m.topic).expect("channel was just added");
        let sequence = entry.1;
        entry.1 = entry.1.wrapping_add(1);
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader { channel_id, sequence, log_time: log_time_ns, publish_time: m.stamp_ns },
            &m.data,
        )?;
        *self.counts.entry(m.topic.clone()).or_default() += 1;
        Ok(())
    }

    /// Write the tool's own metadata record and the summary.
    pub fn finish(mut self, info: &BTreeMap<String, String>) -> mcap::McapResult<W> {
        self.writer
            .write_metadata(&mcap::records::Metadata { name: RECORDER_RECORD.into(), metadata: info.clone() })?;
        self.writer.finish()?;
        Ok(self.writer.into_inner())
    }
}

/// Write one simulated scene to `path` (via `path` + `.part`, renamed when
/// finished and synced).
pub fn write_scene(sim: &SimScene, path: &Path, opts: McapOptions) -> Result<WriteSummary, WriteError> {
    let io = |source| WriteError::Io { path: path.to_owned(), source };
    let mc = |source| WriteError::Mcap { path: path.to_owned(), source };
    let tmp = PathBuf::from(format!("{}{PARTIAL_SUFFIX}", path.display()));
    let file = std::fs::File::create(&tmp).map_err(io)?;
    let library = format!("donkit-sim {}", env!("CARGO_PKG_VERSION"));
    let mut w =
        ConventionWriter::new(BufWriter::new(file), opts, &library, &sim.scene_record().to_map()).map_err(mc)?;
    for m in sim.messages() {
        w.write(&m, m.stamp_ns).map_err(mc)?;
    }
    let counts = w.counts.clone();
    let mut info = BTreeMap::new();
    info.insert("tool".to_owned(), "donkit-sim".to_owned());
    info.insert("version".to_owned(), env!("CARGO_PKG_VERSION").to_owned());
    info.insert("format_version".to_owned(), donkit_schemas::RECORDING_FORMAT_VERSION.to_string());
    info.insert("messages".to_owned(), counts.values().sum::<u64>().to_string());
    let buf = w.finish(&info).map_err(mc)?;
    let file = buf.into_inner().map_err(|e| io(e.into_error()))?;
    file.sync_all().map_err(io)?;
    let bytes = file.metadata().map_err(io)?.len();
    drop(file);
    std::fs::rename(&tmp, path).map_err(io)?;
    Ok(WriteSummary { messages: counts, bytes })
}
