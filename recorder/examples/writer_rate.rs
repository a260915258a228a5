//! Raw rate of the MCAP writer path (no Zenoh): 1280x720 rgb frames of a
//! rendered-looking pattern through `SceneFile` with lz4.
use donkit_recorder::ingest::{Encoding, Incoming};
use donkit_recorder::writer::{FileOptions, SceneFile};
use donkit_schemas::meta::{SceneId, SceneKind, SceneRecord};
fn main() {
    let dir = std::env::args().nth(1).unwrap_or_else(|| "/tmp/wr".into());
    let _ = std::fs::remove_dir_all(&dir);
    let rec = SceneRecord::new(SceneId::parse("w").unwrap(), SceneKind::Sequence);
    for (comp, acc) in [
        (Some(mcap::Compression::Lz4), 1),
        (Some(mcap::Compression::Lz4), 4),
        (Some(mcap::Compression::Lz4), 16),
        (None, 1),
    ] {
        let level = donkit_recorder::writer::lz4_acceleration_level(acc);
        let mut f = SceneFile::create(
            std::path::Path::new(&dir),
            &rec,
            FileOptions { compression: comp, chunk_size_bytes: 16 << 20, compression_level: level },
            "x",
        )
        .unwrap();
        let data = std::fs::read("/tmp/frame720.rgb").unwrap_or_else(|_| vec![7u8; 1280 * 720 * 3]);
        let payload = bytes::Bytes::from(data);
        let t = std::time::Instant::now();
        let n = 600;
        for i in 0..n {
            let m = Incoming {
                topic: "/c/color/image".into(),
                encoding: Encoding::Foxglove(donkit_schemas::msg::MessageKind::RawImage),
                payload: payload.clone(),
                log_time_ns: i,
                publish_time_ns: i,
                seq: None,
                latch_key: None,
                is_image: true,
            };
            f.write(&m, i).unwrap();
        }
        f.flush().unwrap();
        let dt = t.elapsed().as_secs_f64();
        println!(
            "{comp:?} accel {acc}: {:.0} MB/s, file {:.0} MB",
            (n as f64 * payload.len() as f64) / t.elapsed().as_secs_f64() / 1e6,
            std::fs::metadata(f.part_path()).unwrap().len() as f64 / 1e6
        );
        println!("  ({:.0} MB/s incl. flush)", (n as f64 * payload.len() as f64) / dt / 1e6);
        let p = f.part_path().to_owned();
        drop(f.abandon());
        let _ = std::fs::remove_file(p);
    }
}
