//! Raw rate of the scene-file writer (no Zenoh): 600 rendered 1280x720 rgb
//! frames (from `cargo run -p donkit-sim --example dump_frame`, else a flat
//! image) through `SceneFile`, per codec and compressor thread count.

use donkit_recorder::ingest::{Encoding, Incoming};
use donkit_recorder::mcapw::Codec;
use donkit_recorder::writer::{FileOptions, SceneFile};
use donkit_schemas::meta::{SceneId, SceneKind, SceneRecord};

fn main() {
    let dir = std::env::args().nth(1).unwrap_or_else(|| "/tmp/wr".into());
    let _ = std::fs::remove_dir_all(&dir);
    let rec = SceneRecord::new(SceneId::parse("w").unwrap(), SceneKind::Sequence);
    let data = std::fs::read("/tmp/frame720.rgb").unwrap_or_else(|_| vec![7u8; 1280 * 720 * 3]);
    let payload = bytes::Bytes::from(data);
    for (codec, threads) in [(Codec::Lz4 { acceleration: 1 }, 1), (Codec::Lz4 { acceleration: 1 }, 2), (Codec::None, 1)]
    {
        let opts = FileOptions { codec, chunk_size_bytes: 8 << 20, threads, profile: "" };
        let mut f = SceneFile::create(std::path::Path::new(&dir), &rec, opts, "x").unwrap();
        let t = std::time::Instant::now();
        let n = 600u64;
        for i in 0..n {
            let m = Incoming {
                topic: "/c/color/image".into(),
                encoding: Encoding::Foxglove(donkit_schemas::msg::MessageKind::RawImage),
                payload: payload.clone(),
                log_time_ns: i,
                publish_time_ns: i,
                seq: None,
                publisher: None,
                latch_key: None,
                is_image: true,
            };
            f.write(&m, i).unwrap();
        }
        f.flush().unwrap();
        #[allow(clippy::cast_precision_loss, reason = "byte counts as MB, far below 2^52")]
        let (rate, size) = (
            (n as f64 * payload.len() as f64) / t.elapsed().as_secs_f64() / 1e6,
            std::fs::metadata(f.part_path()).unwrap().len() as f64 / 1e6,
        );
        println!("{codec:?}, {threads} compressor thread(s): {rate:.0} MB/s, file {size:.0} MB");
        let p = f.part_path().to_owned();
        drop(f.abandon());
        let _ = std::fs::remove_file(p);
    }
}
