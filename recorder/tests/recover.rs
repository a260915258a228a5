//! Recovery keeps exactly the messages of complete chunks, wherever the
//! file was cut.

use bytes::Bytes;
use donkit_recorder::ingest::{Encoding, Incoming};
use donkit_recorder::mcapw::Codec;
use donkit_recorder::recover::recover;
use donkit_recorder::writer::{FileOptions, SceneFile};
use donkit_schemas::meta::{SceneId, SceneKind, SceneRecord};
use donkit_schemas::msg::MessageKind;

fn msg(i: u64) -> Incoming {
    let t = donkit_schemas::geom::Pose::IDENTITY.to_frame_transform("base", "flange", 1_000 + i);
    Incoming {
        topic: "/tf".into(),
        encoding: Encoding::Foxglove(MessageKind::FrameTransforms),
        payload: Bytes::from(donkit_schemas::msg::encode(&donkit_schemas::msg::FrameTransforms {
            transforms: vec![t],
        })),
        log_time_ns: 2_000 + i,
        publish_time_ns: 1_000 + i,
        seq: None,
        publisher: None,
        latch_key: None,
        is_image: false,
    }
}

#[test]
fn cut_anywhere_keeps_exactly_the_complete_chunks() {
    for compression in [Codec::Lz4 { acceleration: 1 }, Codec::Zstd { level: 1 }, Codec::None] {
        let dir = tempfile::tempdir().unwrap();
        let rec = SceneRecord::new(SceneId::parse("cut").unwrap(), SceneKind::Sequence);
        let mut f = SceneFile::create(
            dir.path(),
            &rec,
            FileOptions { codec: compression, chunk_size_bytes: 1 << 20, threads: 2, profile: "" },
            "test",
        )
        .unwrap();
        for i in 0..30 {
            f.write(&msg(i), 2_000 + i).unwrap();
            if i % 5 == 4 {
                f.flush().unwrap();
            }
        }
        let path = f.finish(&std::collections::BTreeMap::new()).unwrap();
        let full = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&full).unwrap().unwrap();
        let chunks: Vec<(u64, u64)> = summary
            .chunk_indexes
            .iter()
            .map(|c| (c.chunk_start_offset, c.chunk_start_offset + c.chunk_length))
            .collect();
        assert_eq!(chunks.len(), 6, "one chunk per flush");
        let mut cuts = Vec::new();
        for &(start, end) in &chunks {
            cuts.extend([start, start + 1, u64::midpoint(start, end), end - 1, end, end + 1]);
        }
        for cut in cuts {
            // Messages of every chunk that lies wholly before the cut.
            let expect = 5 * chunks.iter().filter(|c| c.1 <= cut).count() as u64;
            let case = dir.path().join(format!("case_{cut}.mcap.part"));
            std::fs::write(&case, &full[..usize::try_from(cut).unwrap()]).unwrap();
            let r = recover(&case, Some(mcap::Compression::Lz4)).unwrap();
            assert_eq!(r.messages, expect, "{compression:?} cut at {cut}");
            let buf = std::fs::read(&r.path).unwrap();
            let stamps: Vec<u64> = mcap::MessageStream::new(&buf).unwrap().map(|m| m.unwrap().publish_time).collect();
            assert_eq!(stamps, (0..expect).map(|i| 1_000 + i).collect::<Vec<_>>());
            let summary = mcap::Summary::read(&buf).unwrap().unwrap();
            assert!(summary.metadata_indexes.iter().any(|m| m.name == "scene"));
        }
    }
}

#[test]
fn not_an_mcap_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("junk.mcap.part");
    std::fs::write(&p, b"definitely not mcap").unwrap();
    let e = recover(&p, None).unwrap_err();
    assert!(e.to_string().contains("junk.mcap.part") && e.to_string().contains("not an MCAP"), "{e}");
}
