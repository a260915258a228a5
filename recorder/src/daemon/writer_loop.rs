//! The writer thread: takes messages and control items off the queue and
//! writes scene files (splitting, stills de-duplication, sequence gaps per
//! publisher, backwards stamps, flush and fsync timers, write errors).

use super::state::{now_ns, Control, Item, Shared};
use crate::config::RecorderConfig;
use crate::ingest::{Encoding, Incoming};
use crate::logging::Verdict;
use crate::status::SceneStatus;
use crate::writer::{next_part, FileOptions, SceneFile, WriteError};
use donkit_schemas::image::{frame_hash_compressed, frame_hash_raw, RawImageView};
use donkit_schemas::meta::{SceneKind, SceneRecord};
use donkit_schemas::msg::{self, MessageKind};
use std::collections::{BTreeMap, HashMap, HashSet};
use std::time::{Duration, Instant};

struct WriterState {
    file: Option<SceneFile>,
    latched: BTreeMap<String, Incoming>,
    seen_frames: HashMap<String, HashSet<[u8; 32]>>,
    last_stamp: HashMap<String, u64>,
    last_seq: HashMap<String, u64>,
    next_flush: Instant,
    next_sync: Instant,
}

fn library() -> String {
    format!("donkit-recorder {}", env!("CARGO_PKG_VERSION"))
}

fn file_options(cfg: &RecorderConfig) -> FileOptions {
    let codec = match cfg.compression {
        crate::config::Compression::Lz4 => crate::mcapw::Codec::Lz4 { acceleration: cfg.lz4_acceleration },
        crate::config::Compression::Zstd => crate::mcapw::Codec::Zstd { level: 1 },
        crate::config::Compression::None => crate::mcapw::Codec::None,
    };
    let profile = if cfg.ros2.source.is_empty() { "" } else { donkit_schemas::ros2::PROFILE_ROS2 };
    FileOptions { codec, chunk_size_bytes: cfg.chunk_size_bytes, threads: cfg.compression_threads, profile }
}

pub(super) fn writer_loop(sh: &Shared) {
    let flush_every = Duration::from_millis(sh.cfg.flush_interval_ms);
    let sync_every = Duration::from_millis(sh.cfg.fsync_interval_ms.max(sh.cfg.flush_interval_ms));
    let mut st = WriterState {
        file: None,
        latched: BTreeMap::new(),
        seen_frames: HashMap::new(),
        last_stamp: HashMap::new(),
        last_seq: HashMap::new(),
        next_flush: Instant::now() + flush_every,
        next_sync: Instant::now() + sync_every,
    };
    loop {
        let deadline = st.next_flush.min(st.next_sync).min(Instant::now() + Duration::from_millis(100));
        match sh.queue.pop_until(deadline) {
            Some(Item::Msg(m)) => on_message(sh, &mut st, &m),
            Some(Item::Control(Control::Start(rec))) => {
                finish_file(sh, &mut st);
                open_file(sh, &mut st, rec);
            }
            Some(Item::Control(Control::Stop)) => finish_file(sh, &mut st),
            Some(Item::Control(Control::Flush(tx))) => {
                if let Some(f) = st.file.as_mut() {
                    if let Err(e) = f.flush() {
                        on_write_error(sh, &mut st, &e);
                    }
                }
                let _ = tx.send(());
            }
            None if sh.queue.is_drained() => {
                finish_file(sh, &mut st);
                return;
            }
            None => {}
        }
        let now = Instant::now();
        if now >= st.next_flush {
            st.next_flush = now + flush_every;
            if let Some(f) = st.file.as_mut() {
                if let Err(e) = f.flush() {
                    on_write_error(sh, &mut st, &e);
                }
            }
        }
        if now >= st.next_sync {
            st.next_sync = now + sync_every;
            if let Some(f) = st.file.as_mut() {
                if let Err(e) = f.sync() {
                    on_write_error(sh, &mut st, &e);
                }
            }
        }
    }
}

fn open_file(sh: &Shared, st: &mut WriterState, mut rec: SceneRecord) {
    rec.part = next_part(&sh.cfg.output_dir, rec.id.as_str());
    st.seen_frames.clear();
    match SceneFile::create(&sh.cfg.output_dir, &rec, file_options(&sh.cfg), &library()) {
        Ok(mut f) => {
            let now = now_ns();
            for m in st.latched.values() {
                if let Err(e) = f.write(m, now) {
                    on_write_error(sh, st, &e);
                    return;
                }
            }
            tracing::info!(scene = %rec.id, part = rec.part, file = %f.part_path().display(), "recording");
            let mut s = sh.status();
            s.state = "recording".into();
            s.scene = Some(SceneStatus {
                id: rec.id.to_string(),
                kind: rec.kind.as_str().into(),
                part: rec.part,
                file: f.part_path().display().to_string(),
                messages: 0,
            });
            st.file = Some(f);
        }
        Err(e) => on_write_error(sh, st, &e),
    }
}

fn finish_file(sh: &Shared, st: &mut WriterState) {
    let Some(f) = st.file.take() else { return };
    let mut info = BTreeMap::new();
    info.insert("tool".to_owned(), "donkit-recorder".to_owned());
    info.insert("version".to_owned(), env!("CARGO_PKG_VERSION").to_owned());
    info.insert("format_version".to_owned(), donkit_schemas::RECORDING_FORMAT_VERSION.to_string());
    info.insert("recorder".to_owned(), sh.cfg.name.clone());
    info.insert("end_time_ns".to_owned(), now_ns().to_string());
    info.insert("messages".to_owned(), f.messages.to_string());
    info.insert("settings".to_owned(), serde_json::to_string(&sh.cfg).unwrap_or_default());
    {
        let s = sh.status();
        let counts: BTreeMap<&String, _> = s.topics.iter().collect();
        info.insert("counts".to_owned(), serde_json::to_string(&counts).unwrap_or_default());
    }
    match f.finish(&info) {
        Ok(path) => {
            tracing::info!(file = %path.display(), "finished");
            if let Some(u) = &sh.upload {
                u.kick();
            }
            let mut s = sh.status();
            s.files.push(path.display().to_string());
            s.scene = None;
            if s.state == "recording" {
                s.state = "idle".into();
            }
        }
        Err(e) => {
            tracing::error!(error = %e, "finishing the file failed; it stays as .part and is recovered at the next start");
            let mut s = sh.status();
            s.errors += 1;
            s.last_error = Some(e.to_string());
            s.state = "error".into();
            s.scene = None;
        }
    }
}

fn on_write_error(sh: &Shared, st: &mut WriterState, e: &WriteError) {
    let disk_full = e.is_disk_full();
    let kept = st.file.take().map(SceneFile::abandon);
    tracing::error!(
        error = %e,
        disk_full,
        kept = ?kept,
        "write failed: the scene is stopped; the file is kept up to its last complete chunk (recover it with `recorder recover`)"
    );
    let mut s = sh.status();
    s.errors += 1;
    s.last_error = Some(if disk_full { format!("disk full: {e}") } else { e.to_string() });
    s.state = "error".into();
    s.scene = None;
}

fn frame_hash(m: &Incoming) -> Option<[u8; 32]> {
    match &m.encoding {
        Encoding::Foxglove(MessageKind::RawImage) => {
            let img: msg::RawImage = prost::Message::decode(m.payload.clone()).ok()?;
            let v = RawImageView::new(&img).ok()?;
            Some(frame_hash_raw(&v))
        }
        Encoding::Foxglove(MessageKind::CompressedImage) => {
            let img: msg::CompressedImage = prost::Message::decode(m.payload.clone()).ok()?;
            Some(frame_hash_compressed(&img.data))
        }
        Encoding::Ros2(c) => match donkit_schemas::ros2::Ros2Type::from_name(&c.ty)? {
            donkit_schemas::ros2::Ros2Type::Image => {
                let img = donkit_schemas::ros2::decode_image(&m.payload).ok()?;
                Some(frame_hash_raw(&RawImageView::new(&img).ok()?))
            }
            donkit_schemas::ros2::Ros2Type::CompressedImage => {
                let img = donkit_schemas::ros2::decode_compressed_image(&m.payload).ok()?;
                Some(frame_hash_compressed(&img.data))
            }
            _ => None,
        },
        _ => None,
    }
}

fn on_message(sh: &Shared, st: &mut WriterState, m: &Incoming) {
    if let Some(seq) = m.seq {
        let stream = match &m.publisher {
            Some(gid) => gid.iter().fold(format!("{}#", m.topic), |mut k, b| {
                use std::fmt::Write as _;
                let _ = write!(k, "{b:02x}");
                k
            }),
            None => m.topic.clone(),
        };
        if let Some(prev) = st.last_seq.insert(stream, seq) {
            if seq > prev + 1 {
                sh.status().topic(&m.topic).upstream_missed += seq - prev - 1;
                if let Verdict::Log { suppressed } = sh.log_limit.check(&m.topic, "gap", m.log_time_ns) {
                    tracing::warn!(
                        topic = m.topic,
                        missed = seq - prev - 1,
                        suppressed,
                        "samples lost upstream (sequence gap)"
                    );
                }
            }
        }
    }
    if let Some(k) = &m.latch_key {
        st.latched.insert(k.clone(), m.clone());
    }
    let Some(file) = st.file.as_mut() else {
        sh.status().topic(&m.topic).idle += 1;
        return;
    };
    if m.is_image && sh.cfg.dedupe_stills && file.record.kind == SceneKind::Stills {
        if let Some(h) = frame_hash(m) {
            if !st.seen_frames.entry(m.topic.clone()).or_default().insert(h) {
                sh.status().topic(&m.topic).duplicates += 1;
                if let Verdict::Log { suppressed } = sh.log_limit.check(&m.topic, "duplicate", m.log_time_ns) {
                    tracing::info!(topic = m.topic, suppressed, "exact duplicate still skipped");
                }
                return;
            }
        }
    }
    if let Some(prev) = st.last_stamp.insert(m.topic.clone(), m.publish_time_ns) {
        if m.publish_time_ns < prev && m.latch_key.is_none() {
            sh.status().topic(&m.topic).backwards += 1;
            if let Verdict::Log { suppressed } = sh.log_limit.check(&m.topic, "backwards", m.log_time_ns) {
                tracing::warn!(
                    topic = m.topic,
                    from_ns = prev,
                    to_ns = m.publish_time_ns,
                    suppressed,
                    "timestamp went backwards"
                );
            }
        }
    }
    match file.write(m, m.log_time_ns) {
        Ok(()) => {
            let mut s = sh.status();
            let t = s.topic(&m.topic);
            t.recorded += 1;
            t.bytes += m.payload.len() as u64;
            if let Some(sc) = s.scene.as_mut() {
                sc.messages += 1;
            }
        }
        Err(e) => {
            sh.status().topic(&m.topic).write_failed += 1;
            on_write_error(sh, st, &e);
            return;
        }
    }
    let split_size = sh.cfg.split_size_bytes > 0 && file.payload_bytes >= sh.cfg.split_size_bytes;
    let split_time =
        sh.cfg.split_duration_s > 0 && file.opened.elapsed() >= Duration::from_secs(sh.cfg.split_duration_s);
    if split_size || split_time {
        let rec = file.record.clone();
        finish_file(sh, st);
        open_file(sh, st, rec);
    }
}
