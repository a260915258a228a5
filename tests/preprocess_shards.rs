//! `preprocess shard` on simulated recordings: the shards read back with the
//! Python `webdataset` package and numpy; byte-identical output for 1 and N
//! threads and across runs; incremental reuse; correspondences checked
//! against the rendered views; clear errors on bad input.

use donkit_preprocess::dataset::{run, Manifest, RunOptions};
use donkit_preprocess::settings::{Pairs, ShardSettings};
use donkit_sim::cell::{SceneSpec, SimScene};
use donkit_sim::mcap_out::{write_scene, McapOptions};
use donkit_sim::motion::PathKind;
use donkit_tests::{all_bytes, run_python};
use std::collections::BTreeMap;
use std::path::Path;

fn recordings(dir: &Path) {
    let s = donkit_tests::cells::small();
    write_scene(
        &SimScene::new(&s, &SceneSpec::sequence("seq-a", PathKind::Orbit, 7, 1)),
        &dir.join("seq-a.mcap"),
        McapOptions::default(),
    )
    .unwrap();
    write_scene(
        &SimScene::new(&s, &SceneSpec::sequence("seq-b", PathKind::Zoom, 6, 2)),
        &dir.join("seq-b.mcap"),
        McapOptions::default(),
    )
    .unwrap();
    let mut st = SceneSpec::stills("still-c", 5, 3);
    st.repeat_every = 2; // configurations 0, 2, 4 captured twice: exact duplicates
    write_scene(&SimScene::new(&s, &st), &dir.join("still-c.mcap"), McapOptions::default()).unwrap();
}

fn settings() -> ShardSettings {
    ShardSettings {
        seed: 11,
        pairs: Pairs::Fixed(3),
        correspondences: 300,
        samples_per_shard: 4,
        render_views: true,
        ..ShardSettings::default()
    }
}

fn run_with(inputs: &Path, out: &Path, s: ShardSettings, threads: usize) -> Manifest {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        run(&RunOptions { inputs: vec![inputs.to_owned()], output: out.to_owned(), settings: s, progress: false })
    })
    .unwrap()
}

#[test]
fn shards_read_back_with_webdataset_and_numpy() {
    let rec = tempfile::tempdir().unwrap();
    recordings(rec.path());
    let out = tempfile::tempdir().unwrap();
    let m = run_with(rec.path(), out.path(), settings(), 2);
    assert_eq!(m.counts["frames"], 7 + 6 + 5);
    assert_eq!(m.counts["duplicates_within_scenes"], 3);
    assert_eq!(m.counts["pairs"], 18 * 3);
    assert_eq!(m.counts["frames_without_pose"], 0);
    let report = run_python("check_shards.py", &[out.path()]);
    assert_eq!(report["samples"], 18);
    assert_eq!(report["pairs"], 54);
    assert_eq!(report["scenes"]["seq-a"]["samples"], 7);
    assert_eq!(report["scenes"]["still-c"]["first"], "still-c-000000");
    // Shard boundaries count samples: 7 frames in shards of 4 → 2 shards.
    let e = m.scenes.iter().find(|e| e.id == "seq-a").unwrap();
    assert_eq!(e.shards, ["shards/seq-a-000000.tar", "shards/seq-a-000001.tar"]);
    // Every output exists with the listed size and hash.
    for o in &m.outputs {
        let b = std::fs::read(out.path().join(&o.path)).unwrap();
        assert_eq!((b.len() as u64, blake3::hash(&b).to_hex().to_string()), (o.size, o.blake3.clone()), "{}", o.path);
    }
}

#[test]
fn identical_bytes_for_one_and_two_threads_and_incremental_reruns() {
    let rec = tempfile::tempdir().unwrap();
    recordings(rec.path());
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    run_with(rec.path(), a.path(), settings(), 1);
    run_with(rec.path(), b.path(), settings(), 2);
    let (ba, bb) = (all_bytes(a.path()), all_bytes(b.path()));
    assert_eq!(ba.keys().collect::<Vec<_>>(), bb.keys().collect::<Vec<_>>());
    for (k, v) in &ba {
        assert!(v == &bb[k], "{} differs between 1 and 2 threads", k.display());
    }
    // A rerun reuses every scene and leaves the bytes as they were.
    let m = run_with(rec.path(), a.path(), settings(), 2);
    assert!(m.scenes.iter().all(|e| e.reused));
    let again = all_bytes(a.path());
    assert_eq!(again.keys().collect::<Vec<_>>(), ba.keys().collect::<Vec<_>>());
    for (k, v) in &ba {
        assert!(v == &again[k], "{} changed on a rerun", k.display());
    }
    // A changed input rebuilds only its scene; a changed setting rebuilds all.
    let s = donkit_tests::cells::small();
    write_scene(
        &SimScene::new(&s, &SceneSpec::sequence("seq-b", PathKind::Zoom, 6, 99)),
        &rec.path().join("seq-b.mcap"),
        McapOptions::default(),
    )
    .unwrap();
    let m = run_with(rec.path(), a.path(), settings(), 2);
    let reused: Vec<(&str, bool)> = m.scenes.iter().map(|e| (e.id.as_str(), e.reused)).collect();
    assert_eq!(reused, [("seq-a", true), ("seq-b", false), ("still-c", true)]);
    let m = run_with(rec.path(), a.path(), ShardSettings { seed: 12, ..settings() }, 2);
    assert!(m.scenes.iter().all(|e| !e.reused));
}

fn decode_png(b: &[u8]) -> (u32, u32, Vec<u8>) {
    let im = image::load_from_memory(b).unwrap().to_rgb8();
    (im.width(), im.height(), im.into_raw())
}

fn members(tar: &[u8]) -> BTreeMap<String, Vec<u8>> {
    let mut m = BTreeMap::new();
    let mut i = 0;
    while i + 512 <= tar.len() && tar[i] != 0 {
        let name = String::from_utf8_lossy(&tar[i..i + 100]).trim_end_matches('\0').to_owned();
        let size = usize::from_str_radix(String::from_utf8_lossy(&tar[i + 124..i + 135]).trim(), 8).unwrap();
        m.insert(name, tar[i + 512..i + 512 + size].to_vec());
        i += 512 + size.div_ceil(512) * 512;
    }
    m
}

#[test]
fn correspondences_match_the_rendered_views() {
    let rec = tempfile::tempdir().unwrap();
    recordings(rec.path());
    let out = tempfile::tempdir().unwrap();
    let mut s = settings();
    s.aug.p[3] = 0.0; // no colour jitter: colours must agree at matching points
    run_with(rec.path(), out.path(), s, 2);
    let tar = std::fs::read(out.path().join("shards/seq-a-000000.tar")).unwrap();
    let m = members(&tar);
    let (w, h, orig) = decode_png(&m["seq-a-000001.rgb.png"]);
    let corr = donkit_format::npy::parse_npy(&m["seq-a-000001.corr.npy"]).unwrap().to_f64();
    let at = |img: &[u8], iw: u32, u: f64, v: f64| -> [f64; 3] {
        let (x, y) = (u.round() as usize, v.round() as usize);
        let i = (y * iw as usize + x) * 3;
        [f64::from(img[i]), f64::from(img[i + 1]), f64::from(img[i + 2])]
    };
    let mut good = Vec::new();
    let mut shuffled = Vec::new();
    for p in 0..3 {
        let (w1, _, v1) = decode_png(&m[&format!("seq-a-000001.v{p}a.png")]);
        let (w2, _, v2) = decode_png(&m[&format!("seq-a-000001.v{p}b.png")]);
        let rows: Vec<&[f64]> = corr[p * 300 * 6..(p + 1) * 300 * 6].chunks(6).filter(|r| !r[0].is_nan()).collect();
        assert!(rows.len() > 200);
        for (k, r) in rows.iter().enumerate() {
            let o = at(&orig, w, r[4].clamp(0.0, f64::from(w - 1)), r[5].clamp(0.0, f64::from(h - 1)));
            let a = at(&v1, w1, r[0], r[1]);
            let b = at(&v2, w2, r[2], r[3]);
            let d = |x: [f64; 3], y: [f64; 3]| (0..3).map(|i| (x[i] - y[i]).abs()).sum::<f64>() / 3.0;
            good.push(d(o, a).max(d(o, b)));
            let other = rows[(k * 7 + 13) % rows.len()];
            shuffled.push(d(o, at(&v2, w2, other[2], other[3])));
        }
    }
    good.sort_by(f64::total_cmp);
    shuffled.sort_by(f64::total_cmp);
    let med = |v: &[f64]| v[v.len() / 2];
    // Views are resampled (bilinear, antialiased) and sampled here at the
    // nearest pixel, so agreement is approximate; shuffled pairs are far off.
    assert!(med(&good) < 12.0, "median colour difference {}", med(&good));
    assert!(med(&shuffled) > 3.0 * med(&good), "shuffled {} vs matched {}", med(&shuffled), med(&good));
}

#[test]
fn bad_input_is_a_clear_error_and_nothing_is_marked_complete() {
    let rec = tempfile::tempdir().unwrap();
    recordings(rec.path());
    let out = tempfile::tempdir().unwrap();
    // A truncated recording.
    let full = std::fs::read(rec.path().join("seq-a.mcap")).unwrap();
    std::fs::write(rec.path().join("seq-a.mcap"), &full[..full.len() / 2]).unwrap();
    let e = run(&RunOptions {
        inputs: vec![rec.path().to_owned()],
        output: out.path().to_owned(),
        settings: settings(),
        progress: false,
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("seq-a.mcap") && e.contains("truncated"), "{e}");
    assert!(!out.path().join("manifest.json").exists(), "no manifest after a failure");
    // A corrupt chunk (bytes flipped inside the data section).
    let mut bad = full.clone();
    for b in &mut bad[5000..5100] {
        *b ^= 0x5a;
    }
    std::fs::write(rec.path().join("seq-a.mcap"), &bad).unwrap();
    let e = run(&RunOptions {
        inputs: vec![rec.path().to_owned()],
        output: out.path().to_owned(),
        settings: settings(),
        progress: false,
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("seq-a.mcap") && e.contains("byte"), "{e}");
    // An unfinished file is skipped with a warning, not an error.
    std::fs::rename(rec.path().join("seq-a.mcap"), rec.path().join("seq-a.mcap.part")).unwrap();
    let m = run(&RunOptions {
        inputs: vec![rec.path().to_owned()],
        output: out.path().to_owned(),
        settings: settings(),
        progress: false,
    })
    .unwrap();
    assert!(m.warnings.iter().any(|w| w.file == "seq-a.mcap.part"));
    assert!(m.scenes.iter().all(|e| e.id != "seq-a"));
}

/// A third-party file: the python-style writer path through the mcap crate.
fn third_party(path: &Path, encoding: &str, schema: Option<donkit_schemas::msg::MessageKind>, payload: &[u8]) {
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(path).unwrap())).unwrap();
    let sid = match schema {
        Some(k) => {
            let s = k.schema();
            w.add_schema(s.name, s.encoding, &s.data).unwrap()
        }
        None => 0,
    };
    let cid = w.add_channel(sid, "/cam/color/image", encoding, &BTreeMap::new()).unwrap();
    w.write_to_known_channel(
        &mcap::records::MessageHeader { channel_id: cid, sequence: 0, log_time: 5, publish_time: 5 },
        payload,
    )
    .unwrap();
    w.finish().unwrap();
}

#[test]
fn undecodable_images_and_unknown_encodings_name_file_and_topic() {
    use donkit_schemas::msg::{self, MessageKind, RawImage};
    let dir = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    let bad_len = msg::encode(&RawImage {
        timestamp: Some(donkit_schemas::timestamp_from_ns(5)),
        width: 4,
        height: 2,
        step: 12,
        encoding: "rgb8".into(),
        data: vec![0; 20].into(),
        frame_id: "c".into(),
    });
    third_party(&dir.path().join("short.mcap"), "protobuf", Some(MessageKind::RawImage), &bad_len);
    let go = || {
        run(&RunOptions {
            inputs: vec![dir.path().to_owned()],
            output: out.path().to_owned(),
            settings: settings(),
            progress: false,
        })
    };
    let e = go().unwrap_err().to_string();
    assert!(e.contains("short.mcap") && e.contains("/cam/color/image") && e.contains("field `data`"), "{e}");
    std::fs::remove_file(dir.path().join("short.mcap")).unwrap();
    third_party(&dir.path().join("cdr.mcap"), "cdr", None, b"\x00\x01");
    let e = go().unwrap_err().to_string();
    assert!(e.contains("cdr.mcap") && e.contains("unsupported image message"), "{e}");
    std::fs::remove_file(dir.path().join("cdr.mcap")).unwrap();
    let jpeg_garbage = msg::encode(&msg::CompressedImage {
        timestamp: Some(donkit_schemas::timestamp_from_ns(5)),
        frame_id: "c".into(),
        data: vec![0xff, 0xd8, 0x00, 0x01].into(),
        format: "jpeg".into(),
    });
    third_party(&dir.path().join("jpg.mcap"), "protobuf", Some(MessageKind::CompressedImage), &jpeg_garbage);
    let e = go().unwrap_err().to_string();
    assert!(e.contains("jpg.mcap") && e.contains("undecodable jpg image"), "{e}");
    assert!(!out.path().join("manifest.json").exists());
}
