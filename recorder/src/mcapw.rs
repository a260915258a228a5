//! An MCAP writer that compresses chunks on worker threads.
//!
//! The single-threaded writer of the `mcap` crate compresses each chunk on
//! the thread that writes messages; LZ4 on camera images runs at about
//! 280 MB/s on one core here, below what a cell with several RGB-D cameras
//! produces. This writer fills a chunk on the calling thread, hands it to a
//! pool of compressor threads, and writes finished chunks in order (so the
//! file is exactly what a sequential writer would produce, chunk for
//! chunk). It writes the same records as the `mcap` crate: header, metadata
//! and schema/channel records in the data section, chunks followed by their
//! message indexes, then data end with the data-section CRC, and a summary
//! (schemas, channels, statistics, chunk indexes, metadata indexes, summary
//! offsets) and footer with the summary CRC.

use std::collections::{BTreeMap, VecDeque};
use std::io::{self, Write};
use std::sync::mpsc;

const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Codec {
    /// LZ4 frame with the given fast acceleration (1 = LZ4's default).
    Lz4 {
        /// Acceleration.
        acceleration: u32,
    },
    /// Zstandard at a level.
    Zstd {
        /// Level.
        level: i32,
    },
    /// None.
    None,
}

impl Codec {
    fn name(self) -> &'static str {
        match self {
            Self::Lz4 { .. } => "lz4",
            Self::Zstd { .. } => "zstd",
            Self::None => "",
        }
    }

    fn compress(self, data: &[u8]) -> io::Result<Vec<u8>> {
        match self {
            Self::None => Ok(data.to_vec()),
            Self::Zstd { level } => zstd::bulk::compress(data, level),
            Self::Lz4 { acceleration } => {
                let level = lz4_acceleration_level(acceleration);
                // No LZ4 frame checksums: the chunk record carries the CRC-32 of
                // the uncompressed data, and hashing twice more costs readers
                // as much time as decompressing.
                let mut enc = lz4::EncoderBuilder::new()
                    .level(level)
                    .block_size(lz4::BlockSize::Max4MB)
                    .checksum(lz4::ContentChecksum::NoChecksum)
                    .block_checksum(lz4::liblz4::BlockChecksum::NoBlockChecksum)
                    .build(Vec::with_capacity(data.len() / 2 + 1024))?;
                enc.write_all(data)?;
                let (out, r) = enc.finish();
                r.map(|()| out)
            }
        }
    }
}

/// The `lz4` crate's compression level for LZ4 fast acceleration `a` (1 =
/// LZ4's default speed; higher is faster and compresses less). LZ4F reads
/// a negative level −k as acceleration k + 1; the crate passes its `u32`
/// through to that C `int`, so −k is written as its two's complement.
#[must_use]
pub fn lz4_acceleration_level(a: u32) -> u32 {
    if a <= 1 {
        0
    } else {
        i32::try_from(1 - i64::from(a)).unwrap_or(i32::MIN).cast_unsigned()
    }
}

/// A length or count in the 32-bit field MCAP stores it in: one that does
/// not fit is an error, never a wrapped field.
fn field_u32(n: usize, what: &str) -> io::Result<u32> {
    u32::try_from(n).map_err(|_| {
        io::Error::new(io::ErrorKind::InvalidInput, format!("{what}: {n} does not fit MCAP's 32-bit field"))
    })
}

/// A count in a 16-bit field.
fn field_u16(n: usize, what: &str) -> io::Result<u16> {
    u16::try_from(n).map_err(|_| {
        io::Error::new(io::ErrorKind::InvalidInput, format!("{what}: {n} does not fit MCAP's 16-bit field"))
    })
}

fn put_str(b: &mut Vec<u8>, s: &str) -> io::Result<()> {
    b.extend_from_slice(&field_u32(s.len(), "string length")?.to_le_bytes());
    b.extend_from_slice(s.as_bytes());
    Ok(())
}

fn put_map(b: &mut Vec<u8>, m: &BTreeMap<String, String>) -> io::Result<()> {
    let mut inner = Vec::new();
    for (k, v) in m {
        put_str(&mut inner, k)?;
        put_str(&mut inner, v)?;
    }
    b.extend_from_slice(&field_u32(inner.len(), "map length")?.to_le_bytes());
    b.extend_from_slice(&inner);
    Ok(())
}

fn record(op: u8, body: &[u8]) -> Vec<u8> {
    let mut r = Vec::with_capacity(9 + body.len());
    r.push(op);
    r.extend_from_slice(&(body.len() as u64).to_le_bytes());
    r.extend_from_slice(body);
    r
}

struct OpenChunk {
    records: Vec<u8>,
    start: u64,
    end: u64,
    index: BTreeMap<u16, Vec<(u64, u64)>>,
}

struct Done {
    compressed: Vec<u8>,
    uncompressed_len: u64,
    crc: u32,
    start: u64,
    end: u64,
    index: BTreeMap<u16, Vec<(u64, u64)>>,
}

struct ChunkIndex {
    start: u64,
    end: u64,
    offset: u64,
    length: u64,
    mi_offsets: BTreeMap<u16, u64>,
    mi_length: u64,
    compressed: u64,
    uncompressed: u64,
}

/// A compressed chunk and the CRC of its uncompressed records.
type Compressed = io::Result<(Vec<u8>, u32)>;
type Job = (Vec<u8>, Codec, mpsc::Sender<Compressed>);

/// The writer. `W` receives the bytes in file order.
pub struct ParallelWriter<W: Write> {
    w: Option<W>,
    pos: u64,
    data_crc: crc32fast::Hasher,
    codec: Codec,
    chunk_size: usize,
    open: Option<OpenChunk>,
    pending: VecDeque<(mpsc::Receiver<Compressed>, OpenChunkMeta)>,
    max_in_flight: usize,
    jobs: Option<mpsc::Sender<Job>>,
    workers: Vec<std::thread::JoinHandle<()>>,
    schemas: BTreeMap<u16, Vec<u8>>,
    channels: BTreeMap<u16, Vec<u8>>,
    chunk_indexes: Vec<ChunkIndex>,
    metadata_indexes: Vec<(u64, u64, String)>,
    channel_counts: BTreeMap<u16, u64>,
    message_count: u64,
    time: Option<(u64, u64)>,
}

struct OpenChunkMeta {
    uncompressed_len: u64,
    start: u64,
    end: u64,
    index: BTreeMap<u16, Vec<(u64, u64)>>,
}

impl<W: Write> ParallelWriter<W> {
    /// Start a file: magic and header.
    pub fn new(
        w: W,
        codec: Codec,
        chunk_size: usize,
        threads: usize,
        profile: &str,
        library: &str,
    ) -> io::Result<Self> {
        let (tx, rx) = mpsc::channel::<Job>();
        let rx = std::sync::Arc::new(std::sync::Mutex::new(rx));
        let workers = (0..threads.max(1))
            .map(|i| {
                let rx = std::sync::Arc::clone(&rx);
                std::thread::Builder::new().name(format!("mcap-compress-{i}")).spawn(move || loop {
                    let job = rx.lock().unwrap_or_else(std::sync::PoisonError::into_inner).recv();
                    let Ok((data, codec, reply)) = job else { return };
                    let crc = crc32fast::hash(&data);
                    let _ = reply.send(codec.compress(&data).map(|c| (c, crc)));
                })
            })
            .collect::<io::Result<Vec<_>>>()?;
        let mut header = Vec::new();
        put_str(&mut header, profile)?;
        put_str(&mut header, library)?;
        let mut s = Self {
            w: Some(w),
            pos: 0,
            data_crc: crc32fast::Hasher::new(),
            codec,
            chunk_size: chunk_size.max(1024),
            open: None,
            pending: VecDeque::new(),
            max_in_flight: threads.max(1) + 1,
            jobs: Some(tx),
            workers,
            schemas: BTreeMap::new(),
            channels: BTreeMap::new(),
            chunk_indexes: Vec::new(),
            metadata_indexes: Vec::new(),
            channel_counts: BTreeMap::new(),
            message_count: 0,
            time: None,
        };
        s.emit(MAGIC)?;
        s.emit(&record(0x01, &header))?;
        Ok(s)
    }

    fn out(&mut self) -> io::Result<&mut W> {
        self.w.as_mut().ok_or_else(|| io::Error::other("writer finished"))
    }

    fn emit(&mut self, b: &[u8]) -> io::Result<()> {
        self.out()?.write_all(b)?;
        self.data_crc.update(b);
        self.pos += b.len() as u64;
        Ok(())
    }

    /// Bytes written so far (the file length once flushed).
    #[must_use]
    pub fn position(&self) -> u64 {
        self.pos
    }

    /// Register a schema (written in the data section right away).
    pub fn add_schema(&mut self, id: u16, name: &str, encoding: &str, data: &[u8]) -> io::Result<()> {
        let mut b = Vec::new();
        b.extend_from_slice(&id.to_le_bytes());
        put_str(&mut b, name)?;
        put_str(&mut b, encoding)?;
        b.extend_from_slice(&field_u32(data.len(), "schema data length")?.to_le_bytes());
        b.extend_from_slice(data);
        let r = record(0x03, &b);
        self.emit(&r)?;
        self.schemas.insert(id, r);
        Ok(())
    }

    /// Register a channel (written in the data section right away).
    pub fn add_channel(
        &mut self,
        id: u16,
        schema_id: u16,
        topic: &str,
        encoding: &str,
        metadata: &BTreeMap<String, String>,
    ) -> io::Result<()> {
        let mut b = Vec::new();
        b.extend_from_slice(&id.to_le_bytes());
        b.extend_from_slice(&schema_id.to_le_bytes());
        put_str(&mut b, topic)?;
        put_str(&mut b, encoding)?;
        put_map(&mut b, metadata)?;
        let r = record(0x04, &b);
        self.emit(&r)?;
        self.channels.insert(id, r);
        Ok(())
    }

    /// Write a metadata record (outside chunks; finishes the open chunk first
    /// so the record lands after every message written before it).
    pub fn write_metadata(&mut self, name: &str, map: &BTreeMap<String, String>) -> io::Result<()> {
        self.flush_chunks()?;
        let mut b = Vec::new();
        put_str(&mut b, name)?;
        put_map(&mut b, map)?;
        let r = record(0x0C, &b);
        let offset = self.pos;
        self.emit(&r)?;
        self.metadata_indexes.push((offset, r.len() as u64, name.to_owned()));
        Ok(())
    }

    /// Append a message to the open chunk.
    pub fn write_message(
        &mut self,
        channel_id: u16,
        sequence: u32,
        log_time: u64,
        publish_time: u64,
        data: &[u8],
    ) -> io::Result<()> {
        let c = self.open.get_or_insert_with(|| OpenChunk {
            records: Vec::with_capacity(self.chunk_size + (1 << 16)),
            start: u64::MAX,
            end: 0,
            index: BTreeMap::new(),
        });
        let offset = c.records.len() as u64;
        c.records.push(0x05);
        c.records.extend_from_slice(&(22 + data.len() as u64).to_le_bytes());
        c.records.extend_from_slice(&channel_id.to_le_bytes());
        c.records.extend_from_slice(&sequence.to_le_bytes());
        c.records.extend_from_slice(&log_time.to_le_bytes());
        c.records.extend_from_slice(&publish_time.to_le_bytes());
        c.records.extend_from_slice(data);
        c.start = c.start.min(log_time);
        c.end = c.end.max(log_time);
        c.index.entry(channel_id).or_default().push((log_time, offset));
        *self.channel_counts.entry(channel_id).or_default() += 1;
        self.message_count += 1;
        self.time = Some(self.time.map_or((log_time, log_time), |(a, b)| (a.min(log_time), b.max(log_time))));
        if c.records.len() >= self.chunk_size {
            self.seal()?;
        }
        self.write_ready(false)
    }

    /// Hand the open chunk to the compressors.
    fn seal(&mut self) -> io::Result<()> {
        let Some(c) = self.open.take() else { return Ok(()) };
        while self.pending.len() >= self.max_in_flight {
            self.write_ready(true)?;
        }
        let (tx, rx) = mpsc::channel();
        let meta =
            OpenChunkMeta { uncompressed_len: c.records.len() as u64, start: c.start, end: c.end, index: c.index };
        self.jobs
            .as_ref()
            .ok_or_else(|| io::Error::other("writer finished"))?
            .send((c.records, self.codec, tx))
            .map_err(|_| io::Error::other("compressor threads are gone"))?;
        self.pending.push_back((rx, meta));
        Ok(())
    }

    /// Write finished chunks in order: all that are ready, or (`wait`) at least the oldest.
    fn write_ready(&mut self, wait: bool) -> io::Result<()> {
        let mut first = wait;
        while let Some((rx, _)) = self.pending.front() {
            let got = if first {
                first = false;
                rx.recv().map_err(|_| io::Error::other("compressor thread died"))?
            } else {
                match rx.try_recv() {
                    Ok(r) => r,
                    Err(mpsc::TryRecvError::Empty) => return Ok(()),
                    Err(mpsc::TryRecvError::Disconnected) => return Err(io::Error::other("compressor thread died")),
                }
            };
            let (_, meta) = self.pending.pop_front().expect("front exists");
            let (compressed, crc) = got?;
            self.write_chunk(&Done {
                compressed,
                uncompressed_len: meta.uncompressed_len,
                crc,
                start: meta.start,
                end: meta.end,
                index: meta.index,
            })?;
        }
        Ok(())
    }

    fn write_chunk(&mut self, d: &Done) -> io::Result<()> {
        let mut b = Vec::with_capacity(64);
        b.extend_from_slice(&d.start.to_le_bytes());
        b.extend_from_slice(&d.end.to_le_bytes());
        b.extend_from_slice(&d.uncompressed_len.to_le_bytes());
        b.extend_from_slice(&d.crc.to_le_bytes());
        put_str(&mut b, self.codec.name())?;
        b.extend_from_slice(&(d.compressed.len() as u64).to_le_bytes());
        let body_len = b.len() + d.compressed.len();
        let offset = self.pos;
        let mut head = vec![0x06];
        head.extend_from_slice(&(body_len as u64).to_le_bytes());
        head.extend_from_slice(&b);
        self.emit(&head)?;
        self.emit(&d.compressed)?;
        let length = self.pos - offset;
        let mi_start = self.pos;
        let mut mi_offsets = BTreeMap::new();
        for (ch, entries) in &d.index {
            let mut body = Vec::with_capacity(6 + entries.len() * 16);
            body.extend_from_slice(&ch.to_le_bytes());
            body.extend_from_slice(&field_u32(entries.len() * 16, "message index length")?.to_le_bytes());
            for (t, o) in entries {
                body.extend_from_slice(&t.to_le_bytes());
                body.extend_from_slice(&o.to_le_bytes());
            }
            mi_offsets.insert(*ch, self.pos);
            self.emit(&record(0x07, &body))?;
        }
        self.chunk_indexes.push(ChunkIndex {
            start: d.start,
            end: d.end,
            offset,
            length,
            mi_offsets,
            mi_length: self.pos - mi_start,
            compressed: d.compressed.len() as u64,
            uncompressed: d.uncompressed_len,
        });
        Ok(())
    }

    /// Close the open chunk, wait for every chunk in flight and write them out.
    pub fn flush_chunks(&mut self) -> io::Result<()> {
        self.seal()?;
        while !self.pending.is_empty() {
            self.write_ready(true)?;
        }
        Ok(())
    }

    /// Everything written so far handed to `W` and flushed.
    pub fn flush(&mut self) -> io::Result<()> {
        self.flush_chunks()?;
        self.out()?.flush()
    }

    /// Data end, summary, footer, magic; returns the inner writer.
    pub fn finish(mut self) -> io::Result<W> {
        self.flush_chunks()?;
        let crc = std::mem::take(&mut self.data_crc).finalize();
        self.emit(&record(0x0F, &crc.to_le_bytes()))?;
        let summary_start = self.pos;
        let mut summary = Vec::new();
        let mut offsets = Vec::new();
        let mut group = |summary: &mut Vec<u8>, op: u8, recs: Vec<Vec<u8>>| {
            if recs.is_empty() {
                return;
            }
            let start = summary_start + summary.len() as u64;
            for r in recs {
                summary.extend_from_slice(&r);
            }
            offsets.push((op, start, summary_start + summary.len() as u64 - start));
        };
        group(&mut summary, 0x03, self.schemas.values().cloned().collect());
        group(&mut summary, 0x04, self.channels.values().cloned().collect());
        let mut st = Vec::new();
        st.extend_from_slice(&self.message_count.to_le_bytes());
        st.extend_from_slice(&field_u16(self.schemas.len(), "schema count")?.to_le_bytes());
        st.extend_from_slice(&field_u32(self.channels.len(), "channel count")?.to_le_bytes());
        st.extend_from_slice(&0u32.to_le_bytes());
        st.extend_from_slice(&field_u32(self.metadata_indexes.len(), "metadata count")?.to_le_bytes());
        st.extend_from_slice(&field_u32(self.chunk_indexes.len(), "chunk count")?.to_le_bytes());
        let (t0, t1) = self.time.unwrap_or((0, 0));
        st.extend_from_slice(&t0.to_le_bytes());
        st.extend_from_slice(&t1.to_le_bytes());
        st.extend_from_slice(&field_u32(self.channel_counts.len() * 10, "channel counts length")?.to_le_bytes());
        for (c, n) in &self.channel_counts {
            st.extend_from_slice(&c.to_le_bytes());
            st.extend_from_slice(&n.to_le_bytes());
        }
        group(&mut summary, 0x0B, vec![record(0x0B, &st)]);
        let cis: Vec<Vec<u8>> = self
            .chunk_indexes
            .iter()
            .map(|ci| {
                let mut b = Vec::new();
                b.extend_from_slice(&ci.start.to_le_bytes());
                b.extend_from_slice(&ci.end.to_le_bytes());
                b.extend_from_slice(&ci.offset.to_le_bytes());
                b.extend_from_slice(&ci.length.to_le_bytes());
                b.extend_from_slice(
                    &field_u32(ci.mi_offsets.len() * 10, "message index offsets length")?.to_le_bytes(),
                );
                for (c, o) in &ci.mi_offsets {
                    b.extend_from_slice(&c.to_le_bytes());
                    b.extend_from_slice(&o.to_le_bytes());
                }
                b.extend_from_slice(&ci.mi_length.to_le_bytes());
                put_str(&mut b, self.codec.name())?;
                b.extend_from_slice(&ci.compressed.to_le_bytes());
                b.extend_from_slice(&ci.uncompressed.to_le_bytes());
                Ok(record(0x08, &b))
            })
            .collect::<io::Result<_>>()?;
        group(&mut summary, 0x08, cis);
        let mis: Vec<Vec<u8>> = self
            .metadata_indexes
            .iter()
            .map(|(o, l, n)| {
                let mut b = Vec::new();
                b.extend_from_slice(&o.to_le_bytes());
                b.extend_from_slice(&l.to_le_bytes());
                put_str(&mut b, n)?;
                Ok(record(0x0D, &b))
            })
            .collect::<io::Result<_>>()?;
        group(&mut summary, 0x0D, mis);
        let summary_offset_start = summary_start + summary.len() as u64;
        for (op, start, len) in offsets {
            let mut b = vec![op];
            b.extend_from_slice(&start.to_le_bytes());
            b.extend_from_slice(&len.to_le_bytes());
            summary.extend_from_slice(&record(0x0E, &b));
        }
        let mut footer = vec![0x02];
        footer.extend_from_slice(&20u64.to_le_bytes());
        footer.extend_from_slice(&summary_start.to_le_bytes());
        footer.extend_from_slice(&summary_offset_start.to_le_bytes());
        let mut h = crc32fast::Hasher::new();
        h.update(&summary);
        h.update(&footer);
        footer.extend_from_slice(&h.finalize().to_le_bytes());
        let w = self.out()?;
        w.write_all(&summary)?;
        w.write_all(&footer)?;
        w.write_all(MAGIC)?;
        w.flush()?;
        self.jobs.take();
        for t in self.workers.drain(..) {
            let _ = t.join();
        }
        self.w.take().ok_or_else(|| io::Error::other("writer finished"))
    }
}

impl<W: Write> Drop for ParallelWriter<W> {
    fn drop(&mut self) {
        self.jobs.take();
        for t in self.workers.drain(..) {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
#[allow(clippy::cast_possible_truncation, reason = "test data of known small sizes")]
mod tests {
    use super::*;

    fn write(codec: Codec, threads: usize) -> Vec<u8> {
        let mut w = ParallelWriter::new(Vec::new(), codec, 4096, threads, "", "test").unwrap();
        let mut meta = BTreeMap::new();
        meta.insert("id".to_owned(), "s".to_owned());
        w.write_metadata("scene", &meta).unwrap();
        w.add_schema(1, "foxglove.RawImage", "protobuf", b"\x0a\x00").unwrap();
        w.add_channel(1, 1, "/a", "protobuf", &BTreeMap::new()).unwrap();
        w.add_channel(2, 0, "/b", "json", &BTreeMap::new()).unwrap();
        for i in 0..500u64 {
            let data = vec![(i % 251) as u8; 100 + (i as usize % 50)];
            w.write_message(1 + (i % 2) as u16, i as u32, 1_000 + i, 2_000 + i, &data).unwrap();
            if i == 250 {
                w.flush().unwrap();
            }
        }
        w.write_metadata("recorder", &BTreeMap::new()).unwrap();
        w.finish().unwrap()
    }

    #[test]
    fn files_read_back_with_the_mcap_crate() {
        for (codec, threads) in [(Codec::Lz4 { acceleration: 1 }, 2), (Codec::Zstd { level: 1 }, 1), (Codec::None, 3)] {
            let buf = write(codec, threads);
            let summary = mcap::Summary::read(&buf).unwrap().expect("summary");
            let stats = summary.stats.as_ref().unwrap();
            assert_eq!(stats.message_count, 500);
            assert_eq!(stats.channel_message_counts[&1], 250);
            assert_eq!((stats.message_start_time, stats.message_end_time), (1_000, 1_499));
            assert_eq!(summary.metadata_indexes.len(), 2);
            assert!(summary.chunk_indexes.len() > 5, "chunks of 4 KiB");
            let msgs: Vec<_> = mcap::MessageStream::new(&buf).unwrap().map(Result::unwrap).collect();
            assert_eq!(msgs.len(), 500);
            assert!(msgs
                .iter()
                .enumerate()
                .all(|(i, m)| m.sequence as usize == i && m.publish_time == 2_000 + i as u64));
            assert_eq!(msgs[1].channel.topic, "/b");
            // Message indexes point at the messages.
            let ci = &summary.chunk_indexes[0];
            let idx = summary.read_message_indexes(&buf, ci).unwrap();
            let total: usize = idx.values().map(Vec::len).sum();
            let chunk_msgs = mcap::read::ChunkReader::new(
                match mcap::parse_record(
                    0x06,
                    &buf[ci.chunk_start_offset as usize + 9..(ci.chunk_start_offset + ci.chunk_length) as usize],
                )
                .unwrap()
                {
                    mcap::records::Record::Chunk { header, .. } => header,
                    _ => panic!("not a chunk"),
                },
                match mcap::parse_record(
                    0x06,
                    &buf[ci.chunk_start_offset as usize + 9..(ci.chunk_start_offset + ci.chunk_length) as usize],
                )
                .unwrap()
                {
                    mcap::records::Record::Chunk { data, .. } => Box::leak(data.into_owned().into_boxed_slice()),
                    _ => panic!("not a chunk"),
                },
            )
            .unwrap()
            .filter(|r| matches!(r, Ok(mcap::records::Record::Message { .. })))
            .count();
            assert_eq!(total, chunk_msgs);
            // Identical input, identical bytes, whatever the thread count.
            assert_eq!(buf, write(codec, 1));
        }
    }
}
