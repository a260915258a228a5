//! Streaming, indexed reading of ROS 1 bags (format 2.0, `#ROSBAG V2.0`;
//! `shared/design/sensors.md`): the bag header gives the index's position,
//! the index gives every connection and chunk, then chunks are read one at
//! a time by offset (uncompressed, lz4 frames as librealsense and `rosbag`
//! write them, or bz2), so memory is bounded by the largest chunk whatever
//! the bag's length. A bag without an index (a recording that was cut off)
//! is walked record by record instead; one whose last record is cut off
//! is an error, not a shorter recording. Messages come out as
//! [`Msg`]s on [`ChannelInfo`]s (message encoding
//! `ros1`, the connection's type as schema), with the same locations
//! (chunk offset, ordinal) as an MCAP file's, so the passes of the pipeline
//! treat both alike.
//!
//! Every length is checked against the bytes present before it sizes
//! anything; errors name the file and the byte offset.

use crate::error::InputError;
use crate::mcapread::{read_at, ChannelInfo, Msg, MAX_CHUNK_BYTES};
use crate::source::Source;
use bytes::Bytes;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::Read;
use std::path::{Path, PathBuf};

/// The bag's first line.
const MAGIC: &[u8; 13] = b"#ROSBAG V2.0\n";

/// Largest record header this reader trusts (a connection's header, with
/// its message definition, is a few KiB).
const MAX_HEADER_BYTES: u64 = 16 << 20;

/// Largest index section this reader reads into memory at once.
const MAX_INDEX_BYTES: u64 = 256 << 20;

const OP_MSG_DATA: u8 = 0x02;
const OP_BAG_HEADER: u8 = 0x03;
const OP_INDEX_DATA: u8 = 0x04;
const OP_CHUNK: u8 = 0x05;
const OP_CHUNK_INFO: u8 = 0x06;
const OP_CONNECTION: u8 = 0x07;

/// A connection of a bag: its topic, type and definition.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Connection {
    /// Topic.
    pub topic: String,
    /// Message type (`sensor_msgs/Image`).
    pub msg_type: String,
    /// The type's md5sum.
    pub md5sum: String,
    /// The full message definition, as the connection record carries it.
    pub message_definition: String,
}

/// A chunk of a bag, from its index (or found by walking an unindexed bag).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BagChunk {
    /// Offset of the chunk record in the file.
    pub offset: u64,
    /// Earliest message time in it, ns (0 when unindexed).
    pub start_ns: u64,
    /// Latest message time in it, ns (0 when unindexed).
    pub end_ns: u64,
}

/// An open ROS 1 bag.
pub struct BagFile {
    /// The path.
    pub path: PathBuf,
    src: Source,
    /// File length.
    pub len: u64,
    /// Channels by connection id (message encoding `ros1`, schema = type).
    pub channels: HashMap<u16, ChannelInfo>,
    /// Connections by id.
    pub connections: BTreeMap<u16, Connection>,
    /// Chunks in file order.
    pub chunks: Vec<BagChunk>,
    /// True when the bag has its index (chunk infos and connections at
    /// `index_pos`).
    pub indexed: bool,
}

/// A record header's fields: (name, value), sliced from the header.
type Fields<'a> = Vec<(&'a [u8], &'a [u8])>;

/// One record: its header fields and its data, sliced from `buf`.
struct RawRecord<'a> {
    fields: Fields<'a>,
    data: &'a [u8],
    /// Bytes the whole record takes.
    len: usize,
}

impl RawRecord<'_> {
    fn field(&self, name: &str) -> Option<&[u8]> {
        self.fields.iter().find(|(n, _)| *n == name.as_bytes()).map(|(_, v)| *v)
    }

    fn op(&self) -> Result<u8, String> {
        match self.field("op") {
            Some([op]) => Ok(*op),
            Some(v) => Err(format!("record field `op` of {} bytes (want 1)", v.len())),
            None => Err("record without an `op` field".into()),
        }
    }

    fn u32(&self, name: &str) -> Result<u32, String> {
        let v = self.field(name).ok_or_else(|| format!("record without its `{name}` field"))?;
        let b: [u8; 4] = v.try_into().map_err(|_| format!("field `{name}` of {} bytes (want 4)", v.len()))?;
        Ok(u32::from_le_bytes(b))
    }

    fn u64(&self, name: &str) -> Result<u64, String> {
        let v = self.field(name).ok_or_else(|| format!("record without its `{name}` field"))?;
        let b: [u8; 8] = v.try_into().map_err(|_| format!("field `{name}` of {} bytes (want 8)", v.len()))?;
        Ok(u64::from_le_bytes(b))
    }

    /// A ROS 1 `time` field (sec u32, nsec u32) in ns.
    fn time_ns(&self, name: &str) -> Result<u64, String> {
        let t = self.u64(name)?;
        let (sec, nsec) = (t & 0xffff_ffff, t >> 32);
        if nsec >= 1_000_000_000 {
            return Err(format!("field `{name}`: {nsec} ns is not below one second"));
        }
        Ok(sec * 1_000_000_000 + nsec)
    }

    fn string(&self, name: &str) -> Result<String, String> {
        let v = self.field(name).ok_or_else(|| format!("record without its `{name}` field"))?;
        std::str::from_utf8(v).map(str::to_owned).map_err(|_| format!("field `{name}` is not UTF-8"))
    }

    fn conn(&self) -> Result<u16, String> {
        let c = self.u32("conn")?;
        u16::try_from(c).map_err(|_| format!("connection id {c} is beyond the 65535 this reader maps"))
    }
}

fn u32_at(buf: &[u8], at: usize, what: &str) -> Result<u32, String> {
    buf.get(at..at + 4)
        .map(|b| u32::from_le_bytes(b.try_into().expect("4 bytes")))
        .ok_or_else(|| format!("{what}: 4 bytes needed at {at}, {} present", buf.len().saturating_sub(at)))
}

/// The header fields of a record header (`field_len` u32, `name=value`).
fn parse_fields(h: &[u8]) -> Result<Fields<'_>, String> {
    let mut fields = Vec::new();
    let mut at = 0;
    while at < h.len() {
        let n = u32_at(h, at, "header field length")? as usize;
        let f = h.get(at + 4..at + 4 + n).ok_or_else(|| format!("header field of {n} bytes runs past its header"))?;
        let eq = f.iter().position(|&b| b == b'=').ok_or("header field without `=`")?;
        fields.push((&f[..eq], &f[eq + 1..]));
        at += 4 + n;
    }
    Ok(fields)
}

/// The record at `at` of an in-memory buffer (a chunk's records or the index).
fn record_at(buf: &[u8], at: usize) -> Result<RawRecord<'_>, String> {
    let hlen = u32_at(buf, at, "record header length")? as usize;
    let h = buf.get(at + 4..at + 4 + hlen).ok_or_else(|| format!("record header of {hlen} bytes runs past the end"))?;
    let dlen = u32_at(buf, at + 4 + hlen, "record data length")? as usize;
    let d0 = at + 8 + hlen;
    let data = buf.get(d0..d0 + dlen).ok_or_else(|| format!("record data of {dlen} bytes runs past the end"))?;
    Ok(RawRecord { fields: parse_fields(h)?, data, len: 8 + hlen + dlen })
}

/// A connection record's data: the connection header (`topic`, `type`,
/// `md5sum`, `message_definition`, …).
fn connection(rec: &RawRecord<'_>) -> Result<(u16, Connection), String> {
    let id = rec.conn()?;
    let fields = parse_fields(rec.data)?;
    let get = |name: &str| -> Result<String, String> {
        let v = fields
            .iter()
            .find(|(n, _)| *n == name.as_bytes())
            .map(|(_, v)| *v)
            .ok_or_else(|| format!("connection {id}: no `{name}` in its header"))?;
        std::str::from_utf8(v).map(str::to_owned).map_err(|_| format!("connection {id}: `{name}` is not UTF-8"))
    };
    let topic = rec.string("topic").or_else(|_| get("topic"))?;
    Ok((
        id,
        Connection {
            topic,
            msg_type: get("type")?,
            md5sum: get("md5sum").unwrap_or_default(),
            message_definition: get("message_definition").unwrap_or_default(),
        },
    ))
}

impl BagFile {
    /// Open a bag and read its index (or walk it when it has none).
    pub fn open(path: &Path) -> Result<Self, InputError> {
        let (file, len) = Source::open(path)?;
        Self::from_source(path, file, len)
    }

    /// Read the index of an opened source (see [`open`](Self::open)).
    pub fn from_source(path: &Path, file: Source, len: u64) -> Result<Self, InputError> {
        let corrupt = |offset, reason: String| InputError::Corrupt { path: path.to_owned(), offset, reason };
        if len < MAGIC.len() as u64 || read_at(&file, path, len, 0, MAGIC.len() as u64)? != MAGIC {
            return Err(corrupt(0, "not a ROS 1 bag: no `#ROSBAG V2.0` line at the start".into()));
        }
        let mut f = Self {
            path: path.to_owned(),
            src: file,
            len,
            channels: HashMap::new(),
            connections: BTreeMap::new(),
            chunks: Vec::new(),
            indexed: false,
        };
        let at = MAGIC.len() as u64;
        let (header, header_len) = f.read_record_at(at)?;
        let rec = record_at(&header, 0).map_err(|r| corrupt(at, format!("bag header: {r}")))?;
        if rec.op().map_err(|r| corrupt(at, r))? != OP_BAG_HEADER {
            return Err(corrupt(at, "the first record is not the bag header".into()));
        }
        let index_pos = rec.u64("index_pos").map_err(|r| corrupt(at, format!("bag header: {r}")))?;
        let conn_count = rec.u32("conn_count").map_err(|r| corrupt(at, format!("bag header: {r}")))?;
        let chunk_count = rec.u32("chunk_count").map_err(|r| corrupt(at, format!("bag header: {r}")))?;
        let first = at + header_len;
        if index_pos != 0 && index_pos >= first && index_pos < len {
            f.read_index(index_pos, conn_count, chunk_count)?;
            f.indexed = true;
        } else {
            f.walk(first)?;
        }
        for (id, c) in &f.connections {
            f.channels.insert(
                *id,
                ChannelInfo { topic: c.topic.clone(), message_encoding: "ros1".into(), schema: c.msg_type.clone() },
            );
        }
        Ok(f)
    }

    /// The whole record at `at` (header and data) and its length.
    fn read_record_at(&mut self, at: u64) -> Result<(Bytes, u64), InputError> {
        let corrupt = |reason: String| InputError::Corrupt { path: self.path.clone(), offset: at, reason };
        let head = read_at(&self.src, &self.path, self.len, at, 4)?;
        let hlen = u64::from(u32::from_le_bytes(head[..4].try_into().expect("4 bytes")));
        if hlen > MAX_HEADER_BYTES {
            return Err(corrupt(format!("record header of {hlen} bytes (this reader trusts {MAX_HEADER_BYTES})")));
        }
        let dl = read_at(&self.src, &self.path, self.len, at + 4 + hlen, 4)?;
        let dlen = u64::from(u32::from_le_bytes(dl[..4].try_into().expect("4 bytes")));
        if dlen > MAX_CHUNK_BYTES {
            return Err(corrupt(format!("record data of {dlen} bytes (this reader's limit is {MAX_CHUNK_BYTES})")));
        }
        let total = 8 + hlen + dlen;
        Ok((Bytes::from(read_at(&self.src, &self.path, self.len, at, total)?), total))
    }

    /// The index at `index_pos`: `conn_count` connection records, then
    /// `chunk_count` chunk infos.
    fn read_index(&mut self, index_pos: u64, conn_count: u32, chunk_count: u32) -> Result<(), InputError> {
        let size = self.len - index_pos;
        let corrupt = |offset: u64, reason: String| InputError::Corrupt { path: self.path.clone(), offset, reason };
        if size > MAX_INDEX_BYTES {
            return Err(corrupt(index_pos, format!("index of {size} bytes (this reader trusts {MAX_INDEX_BYTES})")));
        }
        let buf = read_at(&self.src, &self.path, self.len, index_pos, size)?;
        let mut at = 0usize;
        let (mut conns, mut chunks) = (0u32, 0u32);
        while at < buf.len() {
            let off = index_pos + at as u64;
            let rec = record_at(&buf, at).map_err(|r| corrupt(off, format!("index: {r}")))?;
            match rec.op().map_err(|r| corrupt(off, r))? {
                OP_CONNECTION => {
                    let (id, c) = connection(&rec).map_err(|r| corrupt(off, r))?;
                    self.connections.entry(id).or_insert(c);
                    conns += 1;
                }
                OP_CHUNK_INFO => {
                    let bad = |r: String| corrupt(off, format!("chunk info: {r}"));
                    let offset = rec.u64("chunk_pos").map_err(bad)?;
                    if offset >= index_pos {
                        return Err(bad(format!("chunk at {offset}, not before the index at {index_pos}")));
                    }
                    self.chunks.push(BagChunk {
                        offset,
                        start_ns: rec.time_ns("start_time").map_err(bad)?,
                        end_ns: rec.time_ns("end_time").map_err(bad)?,
                    });
                    chunks += 1;
                }
                _ => {}
            }
            at += rec.len;
        }
        if conns != conn_count || chunks != chunk_count {
            return Err(corrupt(
                index_pos,
                format!(
                    "the bag header announces {conn_count} connections and {chunk_count} chunks, the index has {conns} and {chunks}"
                ),
            ));
        }
        self.chunks.sort_by_key(|c| c.offset);
        self.chunks.dedup_by_key(|c| c.offset);
        Ok(())
    }

    /// An unindexed bag: every chunk and connection from a walk of the
    /// records (connections are also inside the chunks).
    fn walk(&mut self, mut at: u64) -> Result<(), InputError> {
        while at < self.len {
            let (rec_bytes, total) = self.read_record_at(at).map_err(|e| match e {
                InputError::Corrupt { offset, reason, .. } => InputError::Corrupt {
                    path: self.path.clone(),
                    offset,
                    reason: format!(
                        "the bag has no index and its record at byte {at} is cut off or damaged ({reason}): truncated?"
                    ),
                },
                e => e,
            })?;
            let rec = record_at(&rec_bytes, 0).map_err(|r| InputError::Corrupt {
                path: self.path.clone(),
                offset: at,
                reason: r,
            })?;
            match rec.op().map_err(|r| InputError::Corrupt { path: self.path.clone(), offset: at, reason: r })? {
                OP_CHUNK => {
                    let chunk = BagChunk { offset: at, start_ns: 0, end_ns: 0 };
                    let records = self.decompress(&rec_bytes, &rec, at)?;
                    let mut i = 0usize;
                    while i < records.len() {
                        let r = record_at(&records, i).map_err(|r| self.inside(at, i, &r))?;
                        if r.op().map_err(|e| self.inside(at, i, &e))? == OP_CONNECTION {
                            let (id, c) = connection(&r).map_err(|e| self.inside(at, i, &e))?;
                            self.connections.entry(id).or_insert(c);
                        }
                        i += r.len;
                    }
                    self.chunks.push(chunk);
                }
                OP_CONNECTION => {
                    let (id, c) = connection(&rec).map_err(|r| InputError::Corrupt {
                        path: self.path.clone(),
                        offset: at,
                        reason: r,
                    })?;
                    self.connections.entry(id).or_insert(c);
                }
                _ => {}
            }
            at += total;
        }
        Ok(())
    }

    fn inside(&self, chunk: u64, at: usize, reason: &str) -> InputError {
        InputError::Corrupt {
            path: self.path.clone(),
            offset: chunk,
            reason: format!("inside the chunk, at byte {at} of its records: {reason}"),
        }
    }

    /// A chunk record's records, decompressed (checked against its `size`);
    /// an uncompressed chunk's are a slice of `whole`, the record's bytes.
    fn decompress(&self, whole: &Bytes, rec: &RawRecord<'_>, at: u64) -> Result<Bytes, InputError> {
        let corrupt = |reason: String| InputError::Corrupt { path: self.path.clone(), offset: at, reason };
        let compression = rec.string("compression").map_err(|r| corrupt(format!("chunk: {r}")))?;
        let size = u64::from(rec.u32("size").map_err(|r| corrupt(format!("chunk: {r}")))?);
        if size > MAX_CHUNK_BYTES {
            return Err(corrupt(format!("chunk claims {size} bytes uncompressed (limit {MAX_CHUNK_BYTES})")));
        }
        let size = usize::try_from(size).map_err(|_| corrupt("chunk too large for this machine".into()))?;
        let data = rec.data;
        if compression == "none" {
            if data.len() != size {
                return Err(corrupt(format!("uncompressed chunk of {} bytes says {size}", data.len())));
            }
            return Ok(whole.slice_ref(data));
        }
        let mut out = vec![0u8; size];
        let read_exact = |r: &mut dyn Read, out: &mut [u8], what: &str| -> Result<(), InputError> {
            r.read_exact(out)
                .map_err(|e| corrupt(format!("{what} stream shorter than the {size} bytes the chunk says: {e}")))?;
            let mut one = [0u8; 1];
            match r.read(&mut one) {
                Ok(0) => Ok(()),
                Ok(_) => Err(corrupt(format!("{what} stream longer than the {size} bytes the chunk says"))),
                Err(e) => Err(corrupt(format!("{what}: {e}"))),
            }
        };
        match compression.as_str() {
            "lz4" => {
                let mut d = lz4::Decoder::new(data).map_err(|e| corrupt(format!("lz4: {e}")))?;
                read_exact(&mut d, &mut out, "lz4")?;
            }
            "bz2" => {
                let mut d = bzip2::read::BzDecoder::new(data);
                read_exact(&mut d, &mut out, "bz2")?;
            }
            other => {
                return Err(corrupt(format!(
                    "chunk compression `{other}` is not one of a ROS 1 bag's (none, lz4, bz2)"
                )))
            }
        }
        Ok(Bytes::from(out))
    }

    /// The messages of one chunk whose ordinal `keep` accepts, in file order.
    pub fn chunk_messages_where(
        &mut self,
        chunk: &BagChunk,
        keep: &dyn Fn(u32) -> bool,
    ) -> Result<Vec<Msg>, InputError> {
        let at = chunk.offset;
        let (rec_bytes, _) = self.read_record_at(at)?;
        let rec = record_at(&rec_bytes, 0).map_err(|r| InputError::Corrupt {
            path: self.path.clone(),
            offset: at,
            reason: r,
        })?;
        if rec.op().map_err(|r| InputError::Corrupt { path: self.path.clone(), offset: at, reason: r })? != OP_CHUNK {
            return Err(InputError::Corrupt {
                path: self.path.clone(),
                offset: at,
                reason: "not a chunk record".into(),
            });
        }
        let records = self.decompress(&rec_bytes, &rec, at)?;
        let mut out = Vec::new();
        let (mut i, mut ordinal) = (0usize, 0u32);
        while i < records.len() {
            let r = record_at(&records, i).map_err(|e| self.inside(at, i, &e))?;
            match r.op().map_err(|e| self.inside(at, i, &e))? {
                OP_MSG_DATA => {
                    let conn = r.conn().map_err(|e| self.inside(at, i, &e))?;
                    if !self.channels.contains_key(&conn) {
                        return Err(self.inside(
                            at,
                            i,
                            &format!("message on connection {conn}, which the bag never declares"),
                        ));
                    }
                    if keep(ordinal) {
                        let t = r.time_ns("time").map_err(|e| self.inside(at, i, &e))?;
                        out.push(Msg {
                            channel_id: conn,
                            log_time: t,
                            publish_time: t,
                            data: records.slice_ref(r.data),
                            chunk_offset: at,
                            ordinal,
                        });
                    }
                    ordinal += 1;
                }
                OP_CONNECTION | OP_INDEX_DATA => {}
                op => return Err(self.inside(at, i, &format!("record op {op:#04x} inside a chunk"))),
            }
            i += r.len;
        }
        Ok(out)
    }

    /// Visit the messages at (chunk offset, ordinal) that `keep` accepts,
    /// in file order, one chunk in memory at a time.
    pub fn for_each_message_where(
        &mut self,
        keep: &dyn Fn(u64, u32) -> bool,
        mut each: impl FnMut(&ChannelInfo, Msg) -> Result<(), InputError>,
    ) -> Result<(), InputError> {
        let chunks = self.chunks.clone();
        for c in &chunks {
            for m in self.chunk_messages_where(c, &|o| keep(c.offset, o))? {
                let ch = self.channels.get(&m.channel_id).expect("checked in chunk_messages_where");
                each(ch, m)?;
            }
        }
        Ok(())
    }

    /// Visit every message in file order.
    pub fn for_each_message(
        &mut self,
        each: impl FnMut(&ChannelInfo, Msg) -> Result<(), InputError>,
    ) -> Result<(), InputError> {
        self.for_each_message_where(&|_, _| true, each)
    }

    /// Messages at the given (chunk offset, ordinal) locations, in the order asked.
    pub fn fetch(&mut self, wanted: &[(u64, u32)]) -> Result<Vec<Msg>, InputError> {
        let mut by_chunk: BTreeMap<u64, HashSet<u32>> = BTreeMap::new();
        for &(c, o) in wanted {
            by_chunk.entry(c).or_default().insert(o);
        }
        let known: HashMap<u64, BagChunk> = self.chunks.iter().map(|c| (c.offset, *c)).collect();
        let mut found: HashMap<(u64, u32), Msg> = HashMap::new();
        for (c, ords) in &by_chunk {
            let chunk = known.get(c).copied().ok_or_else(|| InputError::Corrupt {
                path: self.path.clone(),
                offset: *c,
                reason: "no chunk at this offset".into(),
            })?;
            for m in self.chunk_messages_where(&chunk, &|o| ords.contains(&o))? {
                found.insert((m.chunk_offset, m.ordinal), m);
            }
        }
        wanted
            .iter()
            .map(|k| {
                found.get(k).cloned().ok_or_else(|| InputError::Corrupt {
                    path: self.path.clone(),
                    offset: k.0,
                    reason: format!("message {} of the chunk is gone (file changed since the scan?)", k.1),
                })
            })
            .collect()
    }
}
