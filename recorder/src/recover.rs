//! Making an unfinished recording whole again (after a crash, a kill -9 or
//! a full disk): every message of every complete chunk is kept, the
//! truncated tail is dropped, and a fresh summary is written.
//!
//! The input is streamed chunk by chunk (memory is bounded by the chunk
//! size); each chunk's CRC is checked before any of its records is used, so
//! a torn chunk contributes nothing.

use donkit_schemas::meta::{PARTIAL_SUFFIX, RECORDER_RECORD};
use mcap::records::Record;
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::collections::{BTreeMap, HashMap};
use std::io::{BufWriter, Read};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Recovery failed.
#[derive(Debug, Error)]
pub enum RecoverError {
    /// File system error.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The output could not be written.
    #[error("{path}: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The error.
        source: mcap::McapError,
    },
    /// Not an MCAP file at all.
    #[error("{path}: not an MCAP file ({reason})")]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What the reader said.
        reason: String,
    },
}

/// What recovery kept.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recovered {
    /// The finished file.
    pub path: PathBuf,
    /// Messages kept.
    pub messages: u64,
    /// Metadata records kept.
    pub metadata: u64,
    /// Byte offset in the input where reading stopped.
    pub stopped_at: u64,
    /// Why reading stopped before a clean end, if it did (e.g. a truncated chunk).
    pub tail: Option<String>,
}

/// The output name of a recovery: `X.mcap.part` → `X.mcap`; anything else → `X.recovered.mcap`.
#[must_use]
pub fn output_path(input: &Path) -> PathBuf {
    let s = input.display().to_string();
    match s.strip_suffix(PARTIAL_SUFFIX) {
        Some(base) => PathBuf::from(base),
        None => PathBuf::from(format!("{}.recovered.mcap", s.trim_end_matches(".mcap"))),
    }
}

/// Recover `input` into [`output_path`]`(input)`; the input is removed
/// when it was a `.part` file and the output is finished.
pub fn recover(input: &Path, compression: Option<mcap::Compression>) -> Result<Recovered, RecoverError> {
    let out_path = output_path(input);
    let tmp = PathBuf::from(format!("{}.recovering", out_path.display()));
    let io_in = |source| RecoverError::Io { path: input.to_owned(), source };
    let mut file = std::fs::File::open(input).map_err(io_in)?;
    let out = std::fs::File::create(&tmp).map_err(|source| RecoverError::Io { path: tmp.clone(), source })?;
    let mc = |source| RecoverError::Mcap { path: tmp.clone(), source };
    let mut w = mcap::WriteOptions::new()
        .compression(compression)
        .profile("")
        .library(format!("donkit-recorder {} (recovered)", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::with_capacity(1 << 20, out))
        .map_err(mc)?;

    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default().with_skip_end_magic(true).with_prevalidate_chunk_crcs(true),
    );
    let mut schemas: HashMap<u16, (String, String, Vec<u8>)> = HashMap::new();
    let mut channels: HashMap<u16, mcap::records::Channel> = HashMap::new();
    let mut new_schema: HashMap<u16, u16> = HashMap::new();
    let mut new_channel: HashMap<u16, u16> = HashMap::new();
    let (mut messages, mut metadata, mut read_total) = (0u64, 0u64, 0u64);
    let mut tail = None;
    let mut seen_header = false;
    'outer: while let Some(ev) = reader.next_event() {
        let ev = match ev {
            Ok(ev) => ev,
            Err(e) => {
                if !seen_header {
                    let _ = std::fs::remove_file(&tmp);
                    return Err(RecoverError::NotMcap { path: input.to_owned(), reason: e.to_string() });
                }
                tail = Some(e.to_string());
                break;
            }
        };
        match ev {
            LinearReadEvent::ReadRequest(n) => {
                let buf = reader.insert(n.max(1 << 16));
                let got = file.read(buf).map_err(io_in)?;
                read_total += got as u64;
                reader.notify_read(got);
            }
            LinearReadEvent::Record { opcode, data } => {
                let rec = match mcap::parse_record(opcode, data) {
                    Ok(r) => r,
                    Err(e) => {
                        tail = Some(format!("unparseable record (opcode {opcode:#04x}): {e}"));
                        break;
                    }
                };
                match rec {
                    Record::Header(_) => seen_header = true,
                    Record::Schema { header, data } => {
                        schemas.insert(header.id, (header.name, header.encoding, data.into_owned()));
                    }
                    Record::Channel(c) => {
                        channels.insert(c.id, c);
                    }
                    Record::Message { header, data } => {
                        let cid = if let Some(id) = new_channel.get(&header.channel_id) {
                            *id
                        } else {
                            let Some(c) = channels.get(&header.channel_id) else {
                                tail = Some(format!("message on unknown channel {}", header.channel_id));
                                break 'outer;
                            };
                            let sid = if c.schema_id == 0 {
                                0
                            } else if let Some(id) = new_schema.get(&c.schema_id) {
                                *id
                            } else {
                                let Some((name, enc, sdata)) = schemas.get(&c.schema_id) else {
                                    tail = Some(format!("channel {} refers to unknown schema {}", c.id, c.schema_id));
                                    break 'outer;
                                };
                                let id = w.add_schema(name, enc, sdata).map_err(mc)?;
                                new_schema.insert(c.schema_id, id);
                                id
                            };
                            let id = w.add_channel(sid, &c.topic, &c.message_encoding, &c.metadata).map_err(mc)?;
                            new_channel.insert(header.channel_id, id);
                            id
                        };
                        let h = mcap::records::MessageHeader { channel_id: cid, ..header };
                        w.write_to_known_channel(&h, &data).map_err(mc)?;
                        messages += 1;
                    }
                    Record::Metadata(m) if m.name != RECORDER_RECORD => {
                        w.write_metadata(&m).map_err(mc)?;
                        metadata += 1;
                    }
                    Record::Attachment { header, data, .. } => {
                        let a = mcap::Attachment {
                            log_time: header.log_time,
                            create_time: header.create_time,
                            name: header.name,
                            media_type: header.media_type,
                            data,
                        };
                        w.attach(&a).map_err(mc)?;
                    }
                    Record::DataEnd(_) | Record::Footer(_) => break,
                    _ => {}
                }
            }
        }
    }
    let mut info = BTreeMap::new();
    info.insert("tool".to_owned(), "donkit-recorder".to_owned());
    info.insert("version".to_owned(), env!("CARGO_PKG_VERSION").to_owned());
    info.insert("format_version".to_owned(), donkit_schemas::RECORDING_FORMAT_VERSION.to_string());
    info.insert("recovered_from".to_owned(), input.display().to_string());
    info.insert("recovered_messages".to_owned(), messages.to_string());
    if let Some(t) = &tail {
        info.insert("recovered_tail".to_owned(), t.clone());
    }
    w.write_metadata(&mcap::records::Metadata { name: RECORDER_RECORD.into(), metadata: info }).map_err(mc)?;
    w.finish().map_err(mc)?;
    let f = w.into_inner().into_inner().map_err(|e| RecoverError::Io { path: tmp.clone(), source: e.into_error() })?;
    f.sync_all().map_err(|source| RecoverError::Io { path: tmp.clone(), source })?;
    drop(f);
    std::fs::rename(&tmp, &out_path).map_err(|source| RecoverError::Io { path: out_path.clone(), source })?;
    if input.to_string_lossy().ends_with(PARTIAL_SUFFIX) {
        std::fs::remove_file(input).map_err(io_in)?;
    }
    Ok(Recovered { path: out_path, messages, metadata, stopped_at: read_total, tail })
}

/// Every `*.mcap.part` file directly in `dir` (left by a crash).
#[must_use]
pub fn unfinished_files(dir: &Path) -> Vec<PathBuf> {
    let Ok(rd) = std::fs::read_dir(dir) else { return Vec::new() };
    let mut v: Vec<PathBuf> = rd
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.to_string_lossy().ends_with(&format!(".mcap{PARTIAL_SUFFIX}")))
        .collect();
    v.sort();
    v
}
