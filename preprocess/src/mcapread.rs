//! Streaming, indexed reading of MCAP files, from disk or from an object
//! store ([`Source`]): the summary is read from the end of the file, then
//! chunks are read one at a time by offset, so memory is bounded by the
//! largest chunk whatever the file size. Files without a summary are read
//! linearly (still chunk by chunk).

use crate::error::InputError;
use crate::source::Source;
use bytes::Bytes;
use mcap::records::{ChunkIndex, Record};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::collections::{BTreeMap, HashMap};
use std::io::Read as _;
use std::path::{Path, PathBuf};

/// A channel of a file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ChannelInfo {
    /// Topic.
    pub topic: String,
    /// Message encoding.
    pub message_encoding: String,
    /// Schema name (empty without schema).
    pub schema: String,
}

/// A message read from a file.
#[derive(Debug, Clone)]
pub struct Msg {
    /// Channel id.
    pub channel_id: u16,
    /// log_time, ns.
    pub log_time: u64,
    /// publish_time, ns.
    pub publish_time: u64,
    /// Payload: a slice of its decompressed chunk, shared, not copied
    /// (clones are cheap; the chunk lives while a payload of it does).
    pub data: Bytes,
    /// Where it is: the chunk's offset (or `u64::MAX` for unindexed files).
    pub chunk_offset: u64,
    /// Ordinal of the message within its chunk (or the file for unindexed files).
    pub ordinal: u32,
}

/// An open recording.
pub struct McapFile {
    /// The path.
    pub path: PathBuf,
    src: Source,
    /// File length.
    pub len: u64,
    /// Channels by id.
    pub channels: HashMap<u16, ChannelInfo>,
    /// Chunks in file order (empty for unindexed files).
    pub chunks: Vec<ChunkIndex>,
    /// Metadata records by name (first wins).
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// True when the file has a summary with chunk indexes.
    pub indexed: bool,
    /// The last chunk read and its records, reused by the next chunk when
    /// no message refers to them any more.
    spare_read: Option<Bytes>,
    spare_records: Option<Bytes>,
}

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Largest chunk this reader decompresses (a chunk header that claims more
/// is corrupt: the recorder writes chunks of a few MiB).
pub(crate) const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// Largest summary section this reader trusts (a real one is a few MiB even
/// for a day of recording); a bigger one is read linearly instead.
const MAX_SUMMARY_BYTES: u64 = 256 << 20;

/// The record opcodes this reader parses; the others (attachments, indexes
/// it does not use, unknown records) are skipped unparsed.
const USED_OPCODES: [u8; 8] = [0x03, 0x04, 0x05, 0x06, 0x08, 0x0C, 0x0D, 0x0F];

/// What `for_each_record` calls for each record: (opcode, body).
type RecordVisitor<'a> = dyn FnMut(u8, &[u8]) -> Result<(), String> + 'a;

/// The records of a chunk record's body, decompressed and CRC-checked, as
/// one buffer: message payloads are handed out as slices of it, without a
/// copy. An uncompressed chunk is a slice of `body` itself. Nothing larger
/// than the chunk header's `uncompressed_size` (at most
/// [`MAX_CHUNK_BYTES`]) is allocated, and a stream that decompresses to
/// another size is an error.
///
/// `reuse` is a buffer of an earlier chunk that nothing refers to any
/// more: decompressing into it zeroes only what it lacks.
fn chunk_records(body: &Bytes, reuse: Option<Vec<u8>>) -> Result<Bytes, String> {
    let Record::Chunk { header, data } = mcap::parse_record(0x06, body).map_err(|e| format!("chunk: {e}"))? else {
        return Err("not a chunk".into());
    };
    if header.uncompressed_size > MAX_CHUNK_BYTES {
        return Err(format!("chunk header claims {} bytes uncompressed", header.uncompressed_size));
    }
    let size = usize::try_from(header.uncompressed_size).map_err(|_| "chunk too large for this machine".to_owned())?;
    let records = match header.compression.as_str() {
        "" => {
            if data.len() != size {
                return Err(format!("uncompressed chunk of {} bytes says {size} bytes", data.len()));
            }
            body.slice_ref(&data)
        }
        "lz4" => {
            let mut out = output(reuse, size);
            let mut d = lz4::Decoder::new(&data[..]).map_err(|e| format!("lz4: {e}"))?;
            d.read_exact(&mut out)
                .map_err(|e| format!("lz4 stream shorter than the {size} bytes the header says: {e}"))?;
            let extra = d.read(&mut [0u8; 1]).map_err(|e| format!("lz4: {e}"))?;
            let (_, end) = d.finish();
            if extra != 0 || end.is_err() {
                return Err(format!("lz4 stream does not end at the {size} bytes the header says"));
            }
            Bytes::from(out)
        }
        "zstd" => {
            let mut out = output(reuse, size);
            let n = zstd::bulk::decompress_to_buffer(&data, &mut out[..]).map_err(|e| format!("zstd: {e}"))?;
            if n != size {
                return Err(format!("zstd stream of {n} bytes, the header says {size}"));
            }
            Bytes::from(out)
        }
        other => return Err(format!("unsupported chunk compression `{other}`")),
    };
    if header.uncompressed_crc != 0 && crc32fast::hash(&records) != header.uncompressed_crc {
        return Err("chunk CRC does not match its records".into());
    }
    Ok(records)
}

/// A buffer of `size` bytes: `reuse` cut or grown (only the growth is
/// zeroed), or a new one.
fn output(reuse: Option<Vec<u8>>, size: usize) -> Vec<u8> {
    let mut out = reuse.unwrap_or_default();
    out.resize(size, 0);
    out
}

/// The buffer under `b` if nothing else refers to it (no copy), for reuse.
fn reclaim(b: Option<Bytes>) -> Option<Vec<u8>> {
    b.and_then(|b| b.try_into_mut().ok()).map(Vec::from)
}

/// Visit the records of a chunk's decompressed records, in order, as
/// (opcode, body), with every length checked.
fn for_each_record(data: &[u8], f: &mut RecordVisitor<'_>) -> Result<(), String> {
    let mut i = 0usize;
    while i < data.len() {
        if i + 9 > data.len() {
            return Err(format!("truncated record header at byte {i} of the chunk"));
        }
        let op = data[i];
        let mut len8 = [0u8; 8];
        len8.copy_from_slice(&data[i + 1..i + 9]);
        let len = u64::from_le_bytes(len8);
        let rec = usize::try_from(len)
            .ok()
            .and_then(|n| (i + 9).checked_add(n))
            .and_then(|end| data.get(i + 9..end))
            .ok_or_else(|| format!("record 0x{op:02x} of {len} bytes runs past the end of the chunk"))?;
        f(op, rec)?;
        i += 9 + rec.len();
    }
    Ok(())
}

/// A payload as a slice of the buffer it was parsed from (no copy), or a
/// copy when it is not inside `src`.
fn payload(src: Option<&Bytes>, data: &[u8]) -> Bytes {
    let d = data.as_ptr_range();
    match src {
        Some(b) if b.as_ptr_range().start <= d.start && d.end <= b.as_ptr_range().end => b.slice_ref(data),
        _ => Bytes::copy_from_slice(data),
    }
}

/// Read `len` bytes at `offset` of a file of `file_len` bytes: a range
/// past the end is an error before anything is allocated.
pub(crate) fn read_at(file: &Source, path: &Path, file_len: u64, offset: u64, len: u64) -> Result<Vec<u8>, InputError> {
    let mut buf = Vec::new();
    read_into(file, path, file_len, offset, len, &mut buf)?;
    Ok(buf)
}

/// [`read_at`] into `buf` (cut or grown to `len`; only the growth is zeroed).
fn read_into(
    file: &Source,
    path: &Path,
    file_len: u64,
    offset: u64,
    len: u64,
    buf: &mut Vec<u8>,
) -> Result<(), InputError> {
    if offset.checked_add(len).is_none_or(|end| end > file_len) {
        return Err(InputError::Corrupt {
            path: path.to_owned(),
            offset,
            reason: format!("{len} bytes asked at {offset}, past the end of the {file_len}-byte file"),
        });
    }
    buf.resize(
        usize::try_from(len).map_err(|_| InputError::Corrupt {
            path: path.to_owned(),
            offset,
            reason: format!("record of {len} bytes is too large"),
        })?,
        0,
    );
    file.read_exact_at(path, offset, buf)
}

/// Parse the records of a byte range (opcode, u64 length, body)*.
fn records_in(buf: &[u8], path: &Path, base: u64) -> Result<Vec<(u64, Record<'static>)>, InputError> {
    let mut out = Vec::new();
    let mut i = 0usize;
    while i < buf.len() {
        let corrupt = |reason: String| InputError::Corrupt { path: path.to_owned(), offset: base + i as u64, reason };
        if i + 9 > buf.len() {
            return Err(corrupt("truncated record header".into()));
        }
        let op = buf[i];
        let mut len8 = [0u8; 8];
        len8.copy_from_slice(&buf[i + 1..i + 9]);
        let len = u64::from_le_bytes(len8);
        let body = usize::try_from(len)
            .ok()
            .and_then(|n| (i + 9).checked_add(n))
            .and_then(|end| buf.get(i + 9..end))
            .ok_or_else(|| corrupt(format!("record 0x{op:02x} of {len} bytes runs past the end")))?;
        if USED_OPCODES.contains(&op) {
            let rec = mcap::parse_record(op, body).map_err(|e| corrupt(format!("record 0x{op:02x}: {e}")))?;
            out.push((base + i as u64, rec.into_owned()));
        }
        i += 9 + body.len();
    }
    Ok(out)
}

impl McapFile {
    /// Open and read the summary (or scan the file for its channels and
    /// metadata when it has none).
    pub fn open(path: &Path) -> Result<Self, InputError> {
        let (src, len) = Source::open(path)?;
        Self::from_source(path, src, len)
    }

    /// Read the summary of an opened source (see [`open`](Self::open)).
    pub fn from_source(path: &Path, src: Source, len: u64) -> Result<Self, InputError> {
        let corrupt =
            |offset, reason: &str| InputError::Corrupt { path: path.to_owned(), offset, reason: reason.to_owned() };
        if len < 8 {
            return Err(corrupt(0, "too short to be an MCAP file"));
        }
        let head = read_at(&src, path, len, 0, 8)?;
        if head != MAGIC {
            return Err(corrupt(0, "no MCAP magic at the start"));
        }
        let mut f = Self {
            path: path.to_owned(),
            src,
            len,
            channels: HashMap::new(),
            chunks: Vec::new(),
            metadata: BTreeMap::new(),
            indexed: false,
            spare_read: None,
            spare_records: None,
        };
        // Footer: [op 0x02][len 20][summary_start u64][summary_offset_start u64][crc u32], then magic.
        let tail_ok = len >= 8 + 37 && {
            let tail = read_at(&f.src, path, len, len - 8, 8)?;
            tail == MAGIC
        };
        if !tail_ok {
            return Err(corrupt(
                len,
                "no MCAP magic at the end: the file is truncated or unfinished (run `recorder recover` on it)",
            ));
        }
        let footer = read_at(&f.src, path, len, len - 37, 29)?;
        if footer[0] != 0x02 {
            return Err(corrupt(len - 37, "no footer record before the end magic"));
        }
        let u64_at = |i: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&footer[i..i + 8]);
            u64::from_le_bytes(b)
        };
        let summary_start = u64_at(9);
        let summary_crc = u32::from_le_bytes([footer[25], footer[26], footer[27], footer[28]]);
        let mut schemas: HashMap<u16, String> = HashMap::new();
        let mut raw_channels = Vec::new();
        let mut meta_idx = Vec::new();
        // The summary is used only when its CRC (over the summary and the
        // footer up to the CRC) holds; otherwise the file is read linearly,
        // so a damaged index loses nothing that the data section still has.
        let summary = if summary_start > 0 && summary_start < len - 37 && len - 37 - summary_start <= MAX_SUMMARY_BYTES
        {
            let buf = read_at(&f.src, path, len, summary_start, len - 37 - summary_start)?;
            let mut crc = crc32fast::Hasher::new();
            crc.update(&buf);
            crc.update(&footer[..25]);
            (summary_crc == 0 || crc.finalize() == summary_crc).then_some(buf)
        } else {
            None
        };
        if let Some(buf) = summary {
            // A summary that does not parse, or points at metadata that does
            // not, is not used: the file is read linearly instead.
            let parsed = (|| -> Result<(), InputError> {
                for (_, rec) in records_in(&buf, path, summary_start)? {
                    match rec {
                        Record::Schema { header, .. } => {
                            schemas.insert(header.id, header.name);
                        }
                        Record::Channel(c) => raw_channels.push(c),
                        Record::ChunkIndex(ci) => f.chunks.push(ci),
                        Record::MetadataIndex(mi) => meta_idx.push(mi),
                        _ => {}
                    }
                }
                for mi in &meta_idx {
                    if mi.length > MAX_SUMMARY_BYTES {
                        return Err(corrupt(mi.offset, "metadata record larger than any this reader trusts"));
                    }
                    let buf = read_at(&f.src, path, len, mi.offset, mi.length)?;
                    for (_, rec) in records_in(&buf, path, mi.offset)? {
                        if let Record::Metadata(m) = rec {
                            f.metadata.entry(m.name).or_insert(m.metadata);
                        }
                    }
                }
                Ok(())
            })();
            if parsed.is_ok() {
                f.indexed = !f.chunks.is_empty();
                f.chunks.sort_by_key(|c| c.chunk_start_offset);
            } else {
                schemas.clear();
                raw_channels.clear();
                f.chunks.clear();
                f.metadata.clear();
            }
        }
        if !f.indexed {
            // No summary: one linear pass for schemas, channels and metadata.
            let mut s = HashMap::new();
            let mut md = BTreeMap::new();
            f.for_each_linear(|rec, _| {
                match rec {
                    Record::Schema { header, .. } => {
                        s.insert(header.id, header.name.clone());
                    }
                    Record::Channel(c) => raw_channels.push(c.clone()),
                    Record::Metadata(m) => {
                        md.entry(m.name.clone()).or_insert_with(|| m.metadata.clone());
                    }
                    _ => {}
                }
                Ok(())
            })?;
            schemas.extend(s);
            f.metadata = md;
        }
        for c in raw_channels {
            let schema = schemas.get(&c.schema_id).cloned().unwrap_or_default();
            f.channels.insert(c.id, ChannelInfo { topic: c.topic, message_encoding: c.message_encoding, schema });
        }
        Ok(f)
    }

    /// Every record in file order, those inside chunks too, with the
    /// buffer that a chunk's records borrow from (`None` outside chunks).
    fn for_each_linear(
        &mut self,
        mut each: impl FnMut(&Record<'_>, Option<&Bytes>) -> Result<(), InputError>,
    ) -> Result<(), InputError> {
        let path = self.path.clone();
        // Bounded: no record or chunk larger than the limit is buffered or
        // decompressed, and a chunk's CRC is checked before its messages.
        let limit = usize::try_from(MAX_CHUNK_BYTES).unwrap_or(usize::MAX);
        let mut reader = LinearReader::new_with_options(
            LinearReaderOptions::default().with_record_length_limit(limit).with_emit_chunks(true),
        );
        let mut pos = 0u64;
        while let Some(ev) = reader.next_event() {
            match ev.map_err(|e| InputError::Corrupt { path: path.clone(), offset: pos, reason: e.to_string() })? {
                LinearReadEvent::ReadRequest(n) => {
                    // A record length that lies asks for more than the file has.
                    let left = self.len.saturating_sub(pos);
                    if n as u64 > left.max(1) {
                        return Err(InputError::Corrupt {
                            path: path.clone(),
                            offset: pos,
                            reason: format!("a record needs {n} more bytes but the file has {left} left"),
                        });
                    }
                    let want = u64::try_from(n.max(self.src.stream_block())).unwrap_or(u64::MAX).min(left);
                    let buf = reader.insert(usize::try_from(want).unwrap_or(usize::MAX));
                    self.src.read_exact_at(&path, pos, buf)?;
                    let got = buf.len();
                    pos += got as u64;
                    reader.notify_read(got);
                }
                LinearReadEvent::Record { opcode, data } => {
                    let corrupt = |reason: String| InputError::Corrupt { path: path.clone(), offset: pos, reason };
                    match opcode {
                        0x0F => break, // DataEnd
                        0x06 => {
                            // A chunk: its records, through the same bounded walk as indexed reads
                            // (the compressed body is copied once out of the reader's buffer).
                            let records = chunk_records(&Bytes::copy_from_slice(data), None).map_err(corrupt)?;
                            let mut failed = None;
                            for_each_record(&records, &mut |op, body| {
                                if !USED_OPCODES.contains(&op) {
                                    return Ok(());
                                }
                                let rec = mcap::parse_record(op, body).map_err(|e| e.to_string())?;
                                if let Err(e) = each(&rec, Some(&records)) {
                                    failed = Some(e);
                                    return Err(String::new());
                                }
                                Ok(())
                            })
                            .map_err(|reason| failed.take().unwrap_or_else(|| corrupt(reason)))?;
                        }
                        op if USED_OPCODES.contains(&op) => {
                            let rec = mcap::parse_record(op, data).map_err(|e| corrupt(e.to_string()))?;
                            each(&rec, None)?;
                        }
                        _ => {}
                    }
                }
            }
        }
        Ok(())
    }

    /// Read the messages of one chunk (by its index), in file order.
    pub fn chunk_messages(&mut self, ci: &ChunkIndex) -> Result<Vec<Msg>, InputError> {
        self.chunk_messages_where(ci, &|_| true)
    }

    /// The messages of one chunk whose ordinal `keep` accepts (the others
    /// are decompressed but not copied).
    pub fn chunk_messages_where(
        &mut self,
        ci: &ChunkIndex,
        keep: &dyn Fn(u32) -> bool,
    ) -> Result<Vec<Msg>, InputError> {
        let path = self.path.clone();
        let corrupt =
            |reason: String| InputError::Corrupt { path: path.clone(), offset: ci.chunk_start_offset, reason };
        if ci.chunk_length > MAX_CHUNK_BYTES || ci.uncompressed_size > MAX_CHUNK_BYTES {
            return Err(corrupt(format!(
                "chunk of {} bytes ({} uncompressed) is larger than this reader's {MAX_CHUNK_BYTES}",
                ci.chunk_length, ci.uncompressed_size
            )));
        }
        let mut raw = reclaim(self.spare_read.take()).unwrap_or_default();
        read_into(&self.src, &path, self.len, ci.chunk_start_offset, ci.chunk_length, &mut raw)?;
        let buf = Bytes::from(raw);
        if buf.len() < 9 || buf[0] != 0x06 {
            return Err(corrupt("the chunk index points at something that is not a chunk".into()));
        }
        let mut len8 = [0u8; 8];
        len8.copy_from_slice(&buf[1..9]);
        if u64::from_le_bytes(len8) != ci.chunk_length - 9 {
            return Err(corrupt(format!(
                "the chunk record is {} bytes but its index says {}",
                u64::from_le_bytes(len8),
                ci.chunk_length - 9
            )));
        }
        let records = chunk_records(&buf.slice(9..), reclaim(self.spare_records.take()))
            .map_err(|e| corrupt(format!("inside chunk: {e}")))?;
        // Kept to be reused by the next chunk once nothing refers to them
        // (the scan drops its messages; fetched messages keep theirs).
        self.spare_read = Some(buf);
        self.spare_records = Some(records.clone());
        let mut out = Vec::new();
        let mut ordinal = 0u32;
        let channels = &mut self.channels;
        for_each_record(&records, &mut |op, body| {
            match op {
                0x05 => {
                    if keep(ordinal) {
                        let Record::Message { header, data } =
                            mcap::parse_record(op, body).map_err(|e| e.to_string())?
                        else {
                            return Err("not a message".into());
                        };
                        out.push(Msg {
                            channel_id: header.channel_id,
                            log_time: header.log_time,
                            publish_time: header.publish_time,
                            data: payload(Some(&records), &data),
                            chunk_offset: ci.chunk_start_offset,
                            ordinal,
                        });
                    }
                    ordinal += 1;
                }
                0x04 => {
                    if let Record::Channel(c) = mcap::parse_record(op, body).map_err(|e| e.to_string())? {
                        channels.entry(c.id).or_insert(ChannelInfo {
                            topic: c.topic,
                            message_encoding: c.message_encoding,
                            schema: String::new(),
                        });
                    }
                }
                _ => {}
            }
            Ok(())
        })
        .map_err(|e| corrupt(format!("inside chunk: {e}")))?;
        Ok(out)
    }

    /// Visit every message in file order, one chunk in memory at a time.
    pub fn for_each_message(
        &mut self,
        each: impl FnMut(&ChannelInfo, Msg) -> Result<(), InputError>,
    ) -> Result<(), InputError> {
        self.for_each_message_where(&|_, _| true, each)
    }

    /// Visit the messages at (chunk offset, ordinal) that `keep` accepts, in
    /// file order; in indexed files the others are not copied. (Unindexed
    /// files are read linearly and `keep` sees `u64::MAX` as the chunk.)
    pub fn for_each_message_where(
        &mut self,
        keep: &dyn Fn(u64, u32) -> bool,
        mut each: impl FnMut(&ChannelInfo, Msg) -> Result<(), InputError>,
    ) -> Result<(), InputError> {
        if self.indexed {
            let chunks = self.chunks.clone();
            for ci in &chunks {
                let offset = ci.chunk_start_offset;
                for m in self.chunk_messages_where(ci, &|o| keep(offset, o))? {
                    each(self.channel(m.channel_id, m.chunk_offset)?, m)?;
                }
            }
            return Ok(());
        }
        // Unindexed: one linear pass; channels are known from the summary-less
        // scan in `open`, or appear in the stream before their messages.
        let mut ordinal = 0u32;
        let mut channels = self.channels.clone();
        let path = self.path.clone();
        self.for_each_linear(|rec, src| {
            match rec {
                Record::Channel(c) => {
                    channels.entry(c.id).or_insert_with(|| ChannelInfo {
                        topic: c.topic.clone(),
                        message_encoding: c.message_encoding.clone(),
                        schema: String::new(),
                    });
                }
                Record::Message { header, data } => {
                    let ch = channels.get(&header.channel_id).ok_or_else(|| InputError::Corrupt {
                        path: path.clone(),
                        offset: 0,
                        reason: format!("message on unknown channel {}", header.channel_id),
                    })?;
                    if !keep(u64::MAX, ordinal) {
                        ordinal += 1;
                        return Ok(());
                    }
                    let m = Msg {
                        channel_id: header.channel_id,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data: payload(src, data),
                        chunk_offset: u64::MAX,
                        ordinal,
                    };
                    ordinal += 1;
                    each(ch, m)?;
                }
                _ => {}
            }
            Ok(())
        })
    }

    fn channel(&self, id: u16, offset: u64) -> Result<&ChannelInfo, InputError> {
        self.channels.get(&id).ok_or_else(|| InputError::Corrupt {
            path: self.path.clone(),
            offset,
            reason: format!("message on unknown channel {id}"),
        })
    }

    /// Messages at the given (chunk offset, ordinal) locations, in the order asked.
    pub fn fetch(&mut self, wanted: &[(u64, u32)]) -> Result<Vec<Msg>, InputError> {
        let mut by_chunk: BTreeMap<u64, Vec<u32>> = BTreeMap::new();
        for &(c, o) in wanted {
            by_chunk.entry(c).or_default().push(o);
        }
        let mut found: HashMap<(u64, u32), Msg> = HashMap::new();
        if self.indexed {
            let chunks: HashMap<u64, ChunkIndex> =
                self.chunks.iter().map(|c| (c.chunk_start_offset, c.clone())).collect();
            for (c, ords) in &by_chunk {
                let ci = chunks.get(c).ok_or_else(|| InputError::Corrupt {
                    path: self.path.clone(),
                    offset: *c,
                    reason: "no chunk at this offset".into(),
                })?;
                for m in self.chunk_messages_where(ci, &|o| ords.contains(&o))? {
                    found.insert((m.chunk_offset, m.ordinal), m);
                }
            }
        } else {
            let want: std::collections::HashSet<(u64, u32)> = wanted.iter().copied().collect();
            self.for_each_message(|_, m| {
                if want.contains(&(m.chunk_offset, m.ordinal)) {
                    found.insert((m.chunk_offset, m.ordinal), m);
                }
                Ok(())
            })?;
        }
        wanted
            .iter()
            .map(|k| {
                found.remove(k).ok_or_else(|| InputError::Corrupt {
                    path: self.path.clone(),
                    offset: k.0,
                    reason: format!("message {} of the chunk is gone (file changed since the scan?)", k.1),
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(path: &Path, chunked: bool) {
        let f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
        let mut w = mcap::WriteOptions::new().use_chunks(chunked).create(f).unwrap();
        let mut meta = BTreeMap::new();
        meta.insert("id".to_owned(), "s".to_owned());
        w.write_metadata(&mcap::records::Metadata { name: "scene".into(), metadata: meta }).unwrap();
        let a = w.add_channel(0, "/a", "json", &BTreeMap::new()).unwrap();
        let b = w.add_channel(0, "/b", "json", &BTreeMap::new()).unwrap();
        for i in 0..5u32 {
            let ch = if i % 2 == 0 { a } else { b };
            let h = mcap::records::MessageHeader {
                channel_id: ch,
                sequence: i,
                log_time: u64::from(i),
                publish_time: u64::from(i),
            };
            w.write_to_known_channel(&h, format!("{{\"i\": {i}}}").as_bytes()).unwrap();
        }
        w.finish().unwrap();
    }

    #[test]
    fn indexed_and_unindexed_files_give_the_same_messages() {
        let dir = tempfile::tempdir().unwrap();
        let mut seen = Vec::new();
        for chunked in [true, false] {
            let p = dir.path().join(format!("f{chunked}.mcap"));
            write(&p, chunked);
            let mut f = McapFile::open(&p).unwrap();
            assert_eq!(f.indexed, chunked);
            assert_eq!(f.metadata["scene"]["id"], "s");
            let mut got = Vec::new();
            let mut locs = Vec::new();
            f.for_each_message(|ch, m| {
                got.push((ch.topic.clone(), m.publish_time, m.data.clone()));
                locs.push((m.chunk_offset, m.ordinal));
                Ok(())
            })
            .unwrap();
            assert_eq!(got.len(), 5);
            let again = f.fetch(&[locs[3], locs[1]]).unwrap();
            assert_eq!((again[0].publish_time, again[1].publish_time), (3, 1));
            seen.push(got);
        }
        assert_eq!(seen[0], seen[1]);
    }

    #[test]
    fn records_it_does_not_use_are_not_parsed() {
        // A short attachment record (mcap's parser would slice past its
        // end) after the header of an unindexed file: skipped, not a panic.
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f.mcap");
        write(&p, false);
        let b = std::fs::read(&p).unwrap();
        let header_len = usize::try_from(u64::from_le_bytes(b[9..17].try_into().unwrap())).unwrap();
        let at = 8 + 9 + header_len;
        let mut bad = b[..at].to_vec();
        bad.push(0x09);
        bad.extend_from_slice(&32u64.to_le_bytes());
        bad.extend_from_slice(&[0u8; 32]);
        bad.extend_from_slice(&b[at..]);
        std::fs::write(&p, &bad).unwrap();
        let mut f = McapFile::open(&p).unwrap();
        let mut n = 0;
        f.for_each_message(|_, _| {
            n += 1;
            Ok(())
        })
        .unwrap();
        assert_eq!(n, 5);
    }

    #[test]
    fn a_damaged_summary_is_not_trusted_and_nothing_is_lost() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f.mcap");
        write(&p, true);
        let mut b = std::fs::read(&p).unwrap();
        let n = b.len();
        let summary_start =
            usize::try_from(u64::from_le_bytes(b[n - 37 + 9..n - 37 + 17].try_into().unwrap())).unwrap();
        // A flipped bit in the summary's last record (inside the CRC's range).
        b[n - 38] ^= 0x10;
        assert!(summary_start < n - 38);
        std::fs::write(&p, &b).unwrap();
        let mut f = McapFile::open(&p).unwrap();
        assert!(!f.indexed, "the summary CRC does not hold: read linearly");
        let mut count = 0;
        f.for_each_message(|_, _| {
            count += 1;
            Ok(())
        })
        .unwrap();
        assert_eq!(count, 5);
        // A chunk index that points past the end is an error, not an allocation.
        let mut g = McapFile::open(&dir.path().join("f.mcap")).unwrap();
        g.indexed = true;
        g.chunks = vec![mcap::records::ChunkIndex {
            message_start_time: 0,
            message_end_time: 0,
            chunk_start_offset: 8,
            chunk_length: u64::MAX / 2,
            message_index_offsets: std::collections::BTreeMap::new(),
            message_index_length: 0,
            compression: String::new(),
            compressed_size: 0,
            uncompressed_size: 0,
        }];
        assert!(g.for_each_message(|_, _| Ok(())).is_err());
    }
}
