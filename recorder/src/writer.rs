//! One MCAP file of a scene: `scene` record right after the header, latched
//! static transforms and calibrations at the start, channels registered
//! once, chunks closed on a timer and on size, fsync on a longer timer,
//! `.part` while being written and renamed when finished.

use crate::ingest::{Encoding, Incoming};
use crate::mcapw::{Codec, ParallelWriter};
use donkit_schemas::meta::{SceneRecord, MCAP_EXTENSION, PARTIAL_SUFFIX, RECORDER_RECORD, SCENE_RECORD};
use donkit_schemas::msg::{MCAP_JSON, MCAP_PROTOBUF};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::Instant;
use thiserror::Error;

/// Writing a recording failed.
#[derive(Debug, Error)]
pub enum WriteError {
    /// File system error (the path says which file).
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

impl WriteError {
    /// True when the underlying error is "no space left on device".
    #[must_use]
    pub fn is_disk_full(&self) -> bool {
        let Self::Io { source, .. } = self;
        // std maps ENOSPC (and Windows' ERROR_DISK_FULL) to `StorageFull`.
        source.kind() == std::io::ErrorKind::StorageFull
    }
}

/// The id of the next schema of a file (ids start at 1; MCAP has 16 bits for them).
fn schema_id(schemas: usize) -> std::io::Result<u16> {
    u16::try_from(schemas + 1).map_err(|_| {
        std::io::Error::new(std::io::ErrorKind::InvalidInput, format!("more than {} schemas in one file", u16::MAX))
    })
}

/// Settings of a file.
#[derive(Debug, Clone, Copy)]
pub struct FileOptions {
    /// Chunk compression.
    pub codec: Codec,
    /// Largest uncompressed chunk.
    pub chunk_size_bytes: u64,
    /// Compressor threads.
    pub threads: usize,
    /// MCAP header profile (`ros2` when ROS 2 sources are recorded, as rosbag2 writes; else empty).
    pub profile: &'static str,
}

/// File name of part `part` of scene `id`: `<id>_<part:03>.mcap`.
#[must_use]
pub fn part_file_name(id: &str, part: u32) -> String {
    format!("{id}_{part:03}.{MCAP_EXTENSION}")
}

/// The next free part number of scene `id` in `dir`: finished and
/// unfinished files count, and so do the files the upload journal lists
/// (uploaded, then deleted locally): a scene recorded again never takes
/// the name of an object in the bucket.
#[must_use]
pub fn next_part(dir: &Path, id: &str) -> u32 {
    let prefix = format!("{id}_");
    let part_of = |name: &str| -> Option<u32> {
        let num = name.strip_prefix(&prefix)?.split('.').next()?;
        (num.len() == 3).then(|| num.parse::<u32>().ok()).flatten()
    };
    let in_dir = std::fs::read_dir(dir).into_iter().flatten().filter_map(Result::ok).filter_map(|e| {
        let name = e.file_name().to_string_lossy().into_owned();
        part_of(&name)
    });
    let uploaded = crate::upload::journal::listed_names(dir);
    in_dir.chain(uploaded.iter().filter_map(|n| part_of(n))).max().map_or(0, |p| p + 1)
}

/// fsync on a thread of its own: the writer thread asks for a sync and
/// goes on writing; requests coalesce while one is running.
struct Syncer {
    tx: Option<std::sync::mpsc::SyncSender<()>>,
    done: Option<std::thread::JoinHandle<Option<std::io::Error>>>,
}

impl Syncer {
    fn new(file: File) -> Self {
        let (tx, rx) = std::sync::mpsc::sync_channel::<()>(1);
        let done = std::thread::Builder::new()
            .name("recorder-fsync".into())
            .spawn(move || {
                let mut last_err = None;
                while rx.recv().is_ok() {
                    if let Err(e) = file.sync_data() {
                        last_err = Some(e);
                    }
                }
                last_err
            })
            .ok();
        Self { tx: Some(tx), done }
    }

    fn request(&self) {
        if let Some(tx) = &self.tx {
            // Full = a sync is pending already: that one covers this request.
            let _ = tx.try_send(());
        }
    }

    /// Stop the thread; the error of the last failed sync, if any.
    fn stop(&mut self) -> Option<std::io::Error> {
        self.tx.take();
        self.done.take().and_then(|h| h.join().ok().flatten())
    }
}

/// An open scene file.
pub struct SceneFile {
    /// Final path.
    pub path: PathBuf,
    part_path: PathBuf,
    writer: ParallelWriter<BufWriter<File>>,
    sync_handle: File,
    syncer: Syncer,
    schemas: HashMap<String, u16>,
    /// Channels by topic: (encoding, channel id, next sequence number).
    channels: HashMap<String, Vec<(Encoding, u16, u32)>>,
    next_id: u16,
    /// When the file was opened.
    pub opened: Instant,
    /// Bytes of message payload written.
    pub payload_bytes: u64,
    /// Messages written.
    pub messages: u64,
    /// Messages per topic.
    pub per_topic: BTreeMap<String, u64>,
    /// File length at the last completed flush (a crash keeps at least this).
    pub flushed_len: u64,
    /// The scene record of this file.
    pub record: SceneRecord,
}

impl SceneFile {
    /// Create `<dir>/<id>_<part>.mcap.part` with the scene record.
    pub fn create(dir: &Path, record: &SceneRecord, opts: FileOptions, library: &str) -> Result<Self, WriteError> {
        let path = dir.join(part_file_name(record.id.as_str(), record.part));
        let part_path = PathBuf::from(format!("{}{PARTIAL_SUFFIX}", path.display()));
        let io = |source| WriteError::Io { path: part_path.clone(), source };
        std::fs::create_dir_all(dir).map_err(|source| WriteError::Io { path: dir.to_owned(), source })?;
        let file = File::options().write(true).create_new(true).open(&part_path).map_err(io)?;
        let sync_handle = file.try_clone().map_err(io)?;
        let syncer = Syncer::new(file.try_clone().map_err(io)?);
        let mut writer = ParallelWriter::new(
            BufWriter::with_capacity(1 << 20, file),
            opts.codec,
            usize::try_from(opts.chunk_size_bytes).unwrap_or(usize::MAX),
            opts.threads,
            opts.profile,
            library,
        )
        .map_err(io)?;
        writer.write_metadata(SCENE_RECORD, &record.to_map()).map_err(io)?;
        let mut f = Self {
            path,
            part_path,
            writer,
            sync_handle,
            syncer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            next_id: 1,
            opened: Instant::now(),
            payload_bytes: 0,
            messages: 0,
            per_topic: BTreeMap::new(),
            flushed_len: 0,
            record: record.clone(),
        };
        // The scene record must survive a crash: write it out now.
        f.flush()?;
        Ok(f)
    }

    /// The `.part` path while writing.
    #[must_use]
    pub fn part_path(&self) -> &Path {
        &self.part_path
    }

    /// The channel of (topic, encoding), registered on first use: its index in the topic's list.
    fn channel(&mut self, topic: &str, enc: &Encoding) -> Result<usize, WriteError> {
        if let Some(i) = self.channels.get(topic).and_then(|v| v.iter().position(|c| c.0 == *enc)) {
            return Ok(i);
        }
        let part = self.part_path.clone();
        let io = move |source| WriteError::Io { path: part.clone(), source };
        let mut metadata = BTreeMap::new();
        let (schema_id, msg_enc) = match enc {
            Encoding::Ros2(c) => {
                let id = if let Some(id) = self.schemas.get(&c.ty) {
                    *id
                } else {
                    let id = schema_id(self.schemas.len()).map_err(&io)?;
                    self.writer
                        .add_schema(id, &c.ty, donkit_schemas::ros2::SCHEMA_ROS2MSG, c.definition.as_bytes())
                        .map_err(&io)?;
                    self.schemas.insert(c.ty.clone(), id);
                    id
                };
                metadata.insert("offered_qos_profiles".to_owned(), c.qos_yaml.clone());
                if let Some(h) = &c.type_hash {
                    metadata.insert("topic_type_hash".to_owned(), h.clone());
                }
                (id, donkit_schemas::ros2::MCAP_CDR.to_owned())
            }
            Encoding::Foxglove(kind) => {
                let s = kind.schema();
                let id = if let Some(id) = self.schemas.get(s.name) {
                    *id
                } else {
                    let id = schema_id(self.schemas.len()).map_err(&io)?;
                    self.writer.add_schema(id, s.name, s.encoding, &s.data).map_err(&io)?;
                    self.schemas.insert(s.name.to_owned(), id);
                    id
                };
                (id, MCAP_PROTOBUF.to_owned())
            }
            Encoding::Json => (0, MCAP_JSON.to_owned()),
            Encoding::Raw(e) => (0, e.clone()),
        };
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1);
        self.writer.add_channel(id, schema_id, topic, &msg_enc, &metadata).map_err(&io)?;
        let list = self.channels.entry(topic.to_owned()).or_default();
        list.push((enc.clone(), id, 0));
        Ok(list.len() - 1)
    }

    /// Write one message (log_time overridable for latched messages).
    pub fn write(&mut self, m: &Incoming, log_time_ns: u64) -> Result<(), WriteError> {
        let i = self.channel(&m.topic, &m.encoding)?;
        let entry = &mut self.channels.get_mut(m.topic.as_str()).expect("just registered")[i];
        let (channel_id, sequence) = (entry.1, entry.2);
        entry.2 = entry.2.wrapping_add(1);
        let part = self.part_path.clone();
        self.writer
            .write_message(channel_id, sequence, log_time_ns, m.publish_time_ns, &m.payload)
            .map_err(|source| WriteError::Io { path: part, source })?;
        self.messages += 1;
        self.payload_bytes += m.payload.len() as u64;
        *self.per_topic.entry(m.topic.clone()).or_default() += 1;
        Ok(())
    }

    /// Close the open chunk and hand it to the OS (write(2)): survives a
    /// crash of the process.
    pub fn flush(&mut self) -> Result<(), WriteError> {
        let part = self.part_path.clone();
        self.writer.flush().map_err(|source| WriteError::Io { path: part, source })?;
        self.flushed_len = self.writer.position();
        Ok(())
    }

    /// Flush, then fsync in the background (survives a power cut once done;
    /// the writer does not wait for it).
    pub fn sync(&mut self) -> Result<(), WriteError> {
        self.flush()?;
        self.syncer.request();
        Ok(())
    }

    /// Write the recorder record and the summary, sync, rename to the final name.
    pub fn finish(mut self, info: &BTreeMap<String, String>) -> Result<PathBuf, WriteError> {
        let part = self.part_path.clone();
        if let Some(source) = self.syncer.stop() {
            return Err(WriteError::Io { path: part, source });
        }
        self.writer
            .write_metadata(RECORDER_RECORD, info)
            .map_err(|source| WriteError::Io { path: part.clone(), source })?;
        let buf = self.writer.finish().map_err(|source| WriteError::Io { path: part.clone(), source })?;
        let file = buf.into_inner().map_err(|e| WriteError::Io { path: part.clone(), source: e.into_error() })?;
        file.sync_all().map_err(|source| WriteError::Io { path: part.clone(), source })?;
        drop(file);
        std::fs::rename(&part, &self.path).map_err(|source| WriteError::Io { path: self.path.clone(), source })?;
        if let Some(dir) = self.path.parent() {
            // Persist the rename.
            if let Ok(d) = File::open(dir) {
                let _ = d.sync_all();
            }
        }
        Ok(self.path)
    }

    /// Give up on the file after a write error: cut it back to the end of the
    /// last complete flush (so it ends on a whole chunk: readable up to there,
    /// and repairable by `recover` later) and leave it as `.part`.
    #[must_use]
    pub fn abandon(mut self) -> PathBuf {
        let _ = self.syncer.stop();
        let len = self.flushed_len;
        let part = self.part_path.clone();
        let handle = self.sync_handle.try_clone();
        // Dropping the writer stops its compressors without writing a summary;
        // the truncation below removes anything past the last complete flush.
        drop(self.writer);
        if let Ok(h) = handle {
            let _ = h.set_len(len);
            let _ = h.sync_all();
        }
        part
    }
}
