//! ROS 1 bags as librealsense records them, written by an independent
//! implementation (`rosbags`, `tests/python/make_ros1_bags.py`: the
//! RealSense Viewer's topic layout, `mono16` depth, `Brown Conrady`
//! calibrations, a bare `tf/0` extrinsic, the depth unit as a Float32 option,
//! device-clock stamps), uncompressed, lz4 and bz2, read back by
//! `preprocess::bag1` and decoded by `schemas::ros1`: every message in order
//! with its time and its fields; damaged bags refused with errors that name
//! the file and the byte offset; a RealSense Viewer bag made into a stills
//! dataset; and simulated recordings as ROS 1 bags (`make_ros_bags.py
//! --ros1`) and as their `rosbags-convert` rosbag2 bags giving the same
//! dataset but for the inputs' names.

use donkit_preprocess::bag1::BagFile;
use donkit_preprocess::error::InputError;
use donkit_schemas::ros1;
use serde_json::Value;
use std::path::{Path, PathBuf};

const FRAMES: usize = 8;

fn bags(dir: &Path) -> Value {
    donkit_tests::run_python("make_ros1_bags.py", &[dir, Path::new(&FRAMES.to_string())])
}

fn hex(b: &[u8]) -> String {
    use std::fmt::Write as _;
    b.iter().fold(String::new(), |mut s, x| {
        let _ = write!(s, "{x:02x}");
        s
    })
}

/// A message read back: topic, type, time (ns), payload, (chunk, ordinal).
type Read = (String, String, u64, Vec<u8>, (u64, u32));

/// Every message of the bag: (topic, type, time, payload).
fn read_all(path: &Path) -> (BagFile, Vec<Read>) {
    let mut f = BagFile::open(path).unwrap();
    let mut out = Vec::new();
    f.for_each_message(|ch, m| {
        out.push((ch.topic.clone(), ch.schema.clone(), m.log_time, m.data.to_vec(), (m.chunk_offset, m.ordinal)));
        Ok(())
    })
    .unwrap();
    (f, out)
}

#[test]
fn librealsense_bags_read_back_in_every_compression() {
    let dir = tempfile::tempdir().unwrap();
    let expected = bags(dir.path());
    let mut payloads: Vec<Vec<Vec<u8>>> = Vec::new();
    for compression in ["none", "lz4", "bz2"] {
        let e = &expected[compression];
        let path = PathBuf::from(e["path"].as_str().unwrap());
        let (f, got) = read_all(&path);
        assert!(f.indexed, "{compression}: the bag's index is read");
        assert!(f.chunks.len() >= 2, "{compression}: several chunks ({})", f.chunks.len());
        let want = e["messages"].as_array().unwrap();
        assert_eq!(got.len(), want.len(), "{compression}: message count");
        for (i, ((topic, ty, t, data, _), w)) in got.iter().zip(want).enumerate() {
            let ctx = format!("{compression}, message {i} ({topic})");
            assert_eq!(topic, w["topic"].as_str().unwrap(), "{ctx}");
            assert_eq!(ty, w["type"].as_str().unwrap(), "{ctx}");
            assert_eq!(*t, w["time_ns"].as_u64().unwrap(), "{ctx}");
            match ros1::Ros1Type::from_name(ty).unwrap() {
                ros1::Ros1Type::Image => {
                    let m = ros1::decode_image(data).unwrap();
                    assert_eq!(m.width, u32::try_from(w["width"].as_u64().unwrap()).unwrap(), "{ctx}");
                    assert_eq!(m.height, u32::try_from(w["height"].as_u64().unwrap()).unwrap(), "{ctx}");
                    assert_eq!(m.encoding, w["encoding"].as_str().unwrap(), "{ctx}");
                    assert_eq!(m.frame_id, "0", "{ctx}");
                    assert_eq!(donkit_schemas::stamp_ns(m.timestamp.as_ref()), w["stamp_ns"].as_u64(), "{ctx}");
                    assert_eq!(m.data.len(), usize::try_from(w["data_len"].as_u64().unwrap()).unwrap(), "{ctx}");
                    assert_eq!(hex(&m.data[..16]), w["data_hex_head"].as_str().unwrap(), "{ctx}");
                }
                ros1::Ros1Type::CameraInfo => {
                    let c = ros1::decode_camera_info(data).unwrap();
                    assert_eq!(c.width, u32::try_from(w["width"].as_u64().unwrap()).unwrap(), "{ctx}");
                    assert_eq!(c.distortion_model, w["model"].as_str().unwrap(), "{ctx}");
                    assert_eq!(c.k[0], w["k0"].as_f64().unwrap(), "{ctx}");
                    assert!(c.p.iter().all(|&v| v == 0.0), "{ctx}: P all zero as librealsense writes it");
                }
                ros1::Ros1Type::Transform => {
                    let p = ros1::decode_transform(data).unwrap();
                    let tr: Vec<f64> =
                        w["translation"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
                    assert_eq!(p.translation.to_vec(), tr, "{ctx}");
                    let q: Vec<f64> =
                        w["rotation_xyzw"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
                    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
                    assert!(
                        (p.rotation.z - q[2] / n).abs() < 1e-12 && (p.rotation.w - q[3] / n).abs() < 1e-12,
                        "{ctx}"
                    );
                }
                ros1::Ros1Type::Float32 => {
                    let v = ros1::decode_float32(data).unwrap();
                    assert_eq!(f64::from(v), w["float32"].as_f64().unwrap(), "{ctx}");
                }
                other => panic!("{ctx}: unexpected {other:?}"),
            }
        }
        payloads.push(got.iter().map(|g| g.3.clone()).collect());
        // Random access by (chunk, ordinal) gives the same bytes.
        let mut f = BagFile::open(&path).unwrap();
        let locs: Vec<(u64, u32)> = [got.len() - 1, 0, got.len() / 2].iter().map(|&i| got[i].4).collect();
        let fetched = f.fetch(&locs).unwrap();
        for (m, &i) in fetched.iter().zip(&[got.len() - 1, 0, got.len() / 2]) {
            assert_eq!(m.data.to_vec(), got[i].3, "{compression}: fetch of message {i}");
        }
    }
    assert_eq!(payloads[0], payloads[1], "lz4 gives the uncompressed bag's payloads");
    assert_eq!(payloads[0], payloads[2], "bz2 gives the uncompressed bag's payloads");
}

fn corrupt_reason(r: Result<impl Sized, InputError>, path: &Path) -> (u64, String) {
    match r {
        Err(InputError::Corrupt { path: p, offset, reason }) => {
            assert_eq!(p, path);
            (offset, reason)
        }
        Err(e) => panic!("{}: not a Corrupt error: {e}", path.display()),
        Ok(_) => panic!("{}: accepted", path.display()),
    }
}

/// The bag read whole: opened, then every message visited.
fn read(path: &Path) -> Result<usize, InputError> {
    let mut f = BagFile::open(path)?;
    let mut n = 0;
    f.for_each_message(|_, _| {
        n += 1;
        Ok(())
    })?;
    Ok(n)
}

/// The offset of the first chunk record's header field `name=` in `b`.
fn chunk_field(b: &[u8], name: &str) -> usize {
    let op = b"op=\x05";
    let chunk = b.windows(op.len()).position(|w| w == op).expect("a chunk record");
    // The chunk's header starts a little before its `op` field; search around it.
    let from = chunk.saturating_sub(64);
    let pat = format!("{name}=");
    from + b[from..].windows(pat.len()).position(|w| w == pat.as_bytes()).expect("the field") + pat.len()
}

#[test]
fn damaged_bags_are_refused_with_file_and_offset() {
    let dir = tempfile::tempdir().unwrap();
    let expected = bags(dir.path());
    let lz4 = PathBuf::from(expected["lz4"]["path"].as_str().unwrap());
    let good = std::fs::read(&lz4).unwrap();
    let write = |name: &str, b: &[u8]| {
        let p = dir.path().join(name);
        std::fs::write(&p, b).unwrap();
        p
    };

    // Not a bag at all.
    let p = write("notabag.bag", b"\x89MCAP0\r\n and more");
    let (off, why) = corrupt_reason(read(&p), &p);
    assert_eq!(off, 0);
    assert!(why.contains("#ROSBAG V2.0"), "{why}");

    // Truncated: the index at the end is gone, and so is part of a chunk.
    let p = write("truncated.bag", &good[..good.len() * 2 / 3]);
    let (_, why) = corrupt_reason(read(&p), &p);
    assert!(why.contains("no index") && why.contains("cut off"), "{why}");

    // A chunk whose uncompressed size lies.
    let mut b = good.clone();
    let at = chunk_field(&b, "size");
    let size = u32::from_le_bytes(b[at..at + 4].try_into().unwrap());
    b[at..at + 4].copy_from_slice(&(size + 7).to_le_bytes());
    let p = write("size_lies.bag", &b);
    let (off, why) = corrupt_reason(read(&p), &p);
    assert!(off > 0 && why.contains(&format!("{} bytes the chunk says", size + 7)), "{off}: {why}");

    // A chunk that claims more than the reader will ever allocate.
    b[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
    let p = write("size_huge.bag", &b);
    let (_, why) = corrupt_reason(read(&p), &p);
    assert!(why.contains("uncompressed (limit"), "{why}");

    // An unknown compression.
    let mut b = good.clone();
    let at = chunk_field(&b, "compression");
    b[at..at + 3].copy_from_slice(b"xz4");
    let p = write("xz4.bag", &b);
    let (_, why) = corrupt_reason(read(&p), &p);
    assert!(why.contains("compression `xz4`") && why.contains("none, lz4, bz2"), "{why}");

    // A wanted topic (librealsense's colour) of a type that is no image:
    // the pipeline's error names the file, the topic and the type.
    {
        use donkit_preprocess::dataset::{run, RunOptions};
        let rec = dir.path().join("wrong");
        std::fs::create_dir_all(&rec).unwrap();
        std::fs::copy(expected["wrong_type"]["path"].as_str().unwrap(), rec.join("wrong.bag")).unwrap();
        let e = run(&RunOptions {
            inputs: vec![rec],
            output: dir.path().join("wrong-ds"),
            settings: donkit_preprocess::settings::ShardSettings::default(),
            progress: false,
        })
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("wrong.bag")
                && e.contains("/device_0/sensor_1/Color_0/image/data")
                && e.contains("unsupported image message: `ros1` `std_msgs/String`"),
            "{e}"
        );
        assert!(!dir.path().join("wrong-ds/manifest.json").exists(), "nothing written as complete");
    }

    // The bag header's counts against the index.
    let mut b = good.clone();
    let pat = b"conn_count=";
    let at = b.windows(pat.len()).position(|w| w == pat).unwrap() + pat.len();
    b[at..at + 4].copy_from_slice(&99u32.to_le_bytes());
    let p = write("counts.bag", &b);
    let (_, why) = corrupt_reason(read(&p), &p);
    assert!(why.contains("announces 99 connections"), "{why}");
}

#[test]
fn a_realsense_viewer_bag_is_a_stills_scene_from_its_colour() {
    use donkit_preprocess::dataset::{run, RunOptions};
    use donkit_preprocess::settings::ShardSettings;
    let dir = tempfile::tempdir().unwrap();
    let expected = bags(dir.path());
    let rec = dir.path().join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    std::fs::copy(expected["lz4"]["path"].as_str().unwrap(), rec.join("d435.bag")).unwrap();
    let settings: ShardSettings =
        serde_json::from_str(r#"{"pairs": {"fixed": 2}, "correspondences": 16, "samples_per_shard": 4}"#).unwrap();
    let out = dir.path().join("ds");
    let m = run(&RunOptions { inputs: vec![rec], output: out.clone(), settings, progress: false }).unwrap();
    assert_eq!(m.scenes.len(), 1);
    let scene = &m.scenes[0];
    assert_eq!(scene.id, "d435");
    assert_eq!(scene.kind, donkit_schemas::meta::SceneKind::Stills, "no /tf: librealsense records stills");
    assert_eq!(scene.frames, FRAMES as u64, "every colour frame, on the device clock");
    assert_eq!(scene.pairs, 2 * FRAMES as u64);
    let said = |a: &str, b: &str| m.warnings.iter().any(|w| w.message.contains(a) && w.message.contains(b));
    assert!(said("Depth_0/image/data", "registered into camera `device_0`"), "{:?}", m.warnings);
    // Colour 100 ms after its depth, 66.7 ms before the next (6 fps): not
    // paired at the default tolerance, and the note says by how much.
    assert!(said("colour frames of camera `device_0`", "is 66.7 ms"), "{:?}", m.warnings);
    let report = donkit_dataset_tools::verify::verify(&out).unwrap();
    assert!(report.problems.is_empty(), "{:?}", report.problems);
}

#[test]
fn a_ros1_bag_and_its_rosbags_convert_rosbag2_bag_give_the_same_dataset() {
    use donkit_preprocess::dataset::{run, RunOptions};
    use donkit_preprocess::settings::{Pairs, ShardSettings};
    use donkit_sim::cell::{SceneSpec, SimScene};
    use donkit_sim::mcap_out::{write_scene, McapOptions};
    use donkit_sim::motion::PathKind;
    let dir = tempfile::tempdir().unwrap();
    let (native, bags, converted) = (dir.path().join("native"), dir.path().join("bags"), dir.path().join("rosbag2"));
    std::fs::create_dir_all(&native).unwrap();
    std::fs::create_dir_all(&converted).unwrap();
    let c = donkit_tests::cells::moving(donkit_tests::cells::small());
    let mut specs: Vec<SceneSpec> =
        (0..3u32).map(|i| SceneSpec::sequence(&format!("wrist-{i}"), PathKind::Orbit, 5, 60 + u64::from(i))).collect();
    specs.push(SceneSpec::stills("bin-stills", 3, 7));
    let mut args: Vec<PathBuf> = vec!["--ros1".into(), bags.clone()];
    for spec in &specs {
        let p = native.join(format!("{}.mcap", spec.id));
        write_scene(&SimScene::new(&c, spec), &p, McapOptions::default()).unwrap();
        args.push(p);
    }
    let arg_refs: Vec<&Path> = args.iter().map(PathBuf::as_path).collect();
    let report = donkit_tests::run_python("make_ros_bags.py", &arg_refs);
    assert_eq!(report["wrist-0"]["/camera/camera/color/image_raw"], 5, "{report}");
    // rosbags-convert, the independent converter users run, into rosbag2.
    for spec in &specs {
        donkit_tests::rosbags_convert(&bags.join(format!("{}.bag", spec.id)), &converted.join(spec.id.as_str()));
    }
    let settings = ShardSettings {
        seed: 5,
        pairs: Pairs::Fixed(2),
        correspondences: 16,
        samples_per_shard: 4,
        folds: Some(3),
        ..ShardSettings::default()
    };
    let go = |input: &Path, out: &Path| {
        run(&RunOptions {
            inputs: vec![input.to_owned()],
            output: out.to_owned(),
            settings: settings.clone(),
            progress: false,
        })
        .unwrap()
    };
    let (out_1, out_2) = (dir.path().join("out-ros1"), dir.path().join("out-ros2"));
    let m1 = go(&bags, &out_1);
    let m2 = go(&converted, &out_2);
    let kinds = |m: &donkit_preprocess::dataset::Manifest| -> Vec<(String, String, u64)> {
        m.scenes.iter().map(|e| (e.id.clone(), e.kind.as_str().to_owned(), e.frames)).collect()
    };
    assert_eq!(kinds(&m1), kinds(&m2));
    assert_eq!(m1.scenes.iter().filter(|e| e.kind == donkit_schemas::meta::SceneKind::Sequence).count(), 3);
    assert!(m1.counts["geometric_pairs"] > 0 && m1.counts["match_pairs"] > 0, "{:?}", m1.counts);
    let (b1, b2) = (donkit_tests::dataset_bytes(&out_1), donkit_tests::dataset_bytes(&out_2));
    assert_eq!(b1.keys().collect::<Vec<_>>(), b2.keys().collect::<Vec<_>>());
    for (p, b) in &b1 {
        assert!(b == &b2[p], "{p} differs between the ROS 1 bag and its rosbag2 conversion");
    }
    assert!(b1.keys().any(|p| p.starts_with("shards/")) && b1.keys().any(|p| p.starts_with("matches/")));
}
