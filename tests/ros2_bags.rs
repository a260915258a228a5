//! `preprocess shard --folds 8` on rosbag2 bags as a ROS 2 cell leaves
//! them. The bags are written by the Python `rosbags` package (CDR
//! serialized there, not here) from the simulated cell: realsense-ros topics
//! for the wrist camera (rgb8, aligned 16UC1 depth), zivid-ros topics for the
//! bin camera (rgba8, 32FC1 metres with NaN), `/tf` and `/tf_static`, and
//! lens distortion in both cameras' CameraInfo. The match tables pass the
//! exact-truth checks of `tables_truth.rs` through the lens model, and are
//! byte-identical to the tables of the same scenes recorded in our own
//! conventions. Bad bags are clear errors naming file and topic, with no
//! manifest written.

use donkit_format::npy::Array;
use donkit_preprocess::dataset::{run, Manifest, RunOptions};
use donkit_preprocess::scene::load_scene_map;
use donkit_preprocess::settings::{Pairs, ShardSettings};
use donkit_schemas::calib::{Distortion, Intrinsics};
use donkit_schemas::meta::{InvarianceAxis, SceneRole};
use donkit_schemas::ros2::{self, CdrWriter};
use donkit_sim::cell::{CellSettings, SceneSpec, SimScene};
use donkit_sim::mcap_out::{write_scene, McapOptions};
use donkit_sim::motion::PathKind;
use donkit_tests::truth::{score_row, tables, Score};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

fn cell() -> CellSettings {
    let mut s = donkit_tests::cells::moving(donkit_tests::cells::qvga());
    // A RealSense-like colour lens (plumb_bob) and a Zivid-like one (rational_polynomial),
    // strong enough that ignoring them would cost pixels at the borders.
    s.wrist.intrinsics = s.wrist.intrinsics.with_distortion(Distortion::PlumbBob([-0.11, 0.07, 8e-4, -6e-4, -0.02]));
    let bin = s.bin.intrinsics.clone();
    s.bin.intrinsics = bin.with_distortion(Distortion::Rational([0.4, -0.2, 3e-4, 2e-4, 0.01, 0.45, -0.15, 0.02]));
    s
}

fn specs() -> Vec<SceneSpec> {
    let mut v: Vec<SceneSpec> = (0..8u32)
        .map(|i| SceneSpec::sequence(&format!("wrist-{i:02}"), PathKind::Orbit, 10, 40 + u64::from(i)))
        .collect();
    let mut inv = SceneSpec::sequence("inv-twist", PathKind::Twist, 5, 5);
    inv.role = SceneRole::Invariance(InvarianceAxis::Twist);
    v.push(inv);
    let mut stills = SceneSpec::stills("bin-stills", 4, 9);
    stills.role = SceneRole::Holdout;
    stills.repeat_every = 4;
    v.push(stills);
    v
}

fn settings() -> ShardSettings {
    let mut s = ShardSettings {
        seed: 11,
        pairs: Pairs::Fixed(1),
        correspondences: 32,
        samples_per_shard: 64,
        folds: Some(8),
        ..ShardSettings::default()
    };
    s.tables.match_pairs = 20;
    s.tables.match_keypoints = 100;
    s.tables.geometric_pairs = 10;
    s.tables.geometric_correspondences = 200;
    s.tables.fixed_base_keypoints = 200;
    s
}

fn go(inputs: &[PathBuf], out: &Path, s: &ShardSettings) -> Result<Manifest, String> {
    run(&RunOptions { inputs: inputs.to_vec(), output: out.to_owned(), settings: s.clone(), progress: false })
        .map_err(|e| e.to_string())
}

/// Score a match table of `k` keypoints per row against the truth.
fn score(sim: &SimScene, t: &BTreeMap<String, Array>, k: usize, s: &mut Score) {
    let (fa, fb, uva, uvb) = (t["frame_a"].to_f64(), t["frame_b"].to_f64(), t["uv_a"].to_f64(), t["uv_b"].to_f64());
    for p in 0..fa.len() {
        let row = p * k * 2..(p + 1) * k * 2;
        score_row(sim, fa[p] as u32, fb[p] as u32, &uva[row.clone()], &uvb[row], s, true);
    }
}

#[test]
fn rosbags_bags_preprocess_like_our_recordings_and_pass_the_truth_checks() {
    let dir = tempfile::tempdir().unwrap();
    let (native, bags) = (dir.path().join("native"), dir.path().join("bags"));
    std::fs::create_dir_all(&native).unwrap();
    let c = cell();
    let sims: Vec<SimScene> = specs().iter().map(|s| SimScene::new(&c, s)).collect();
    let mut files = Vec::new();
    for sim in &sims {
        let p = native.join(format!("{}.mcap", sim.spec.id));
        write_scene(sim, &p, McapOptions::default()).unwrap();
        files.push(p);
    }
    let mut args: Vec<&Path> = vec![&bags];
    args.extend(files.iter().map(PathBuf::as_path));
    let report = donkit_tests::run_python("make_ros_bags.py", &args);
    assert_eq!(report["wrist-00"]["/camera/camera/color/image_raw"], 10, "{report}");
    assert_eq!(report["bin-stills"]["/color/image_color"], 5, "4 configurations, one triggered twice");
    assert!(bags.join("wrist-00/metadata.yaml").is_file() && bags.join("wrist-00/wrist-00.mcap").is_file());

    // Bags carry no scene record: roles come from a scene map.
    let map = dir.path().join("scenes.toml");
    std::fs::write(
        &map,
        "[[scene]]\ninput = \"inv-twist\"\nrole = \"invariance:twist\"\n\n\
         [[scene]]\ninput = \"bin-stills\"\nrole = \"holdout\"\n",
    )
    .unwrap();
    let s = settings();
    let mut sb = s.clone();
    sb.scene_map = Some(load_scene_map(&map).unwrap());
    let out_b = dir.path().join("out-bags");
    let mb = go(std::slice::from_ref(&bags), &out_b, &sb).unwrap();
    let out_n = dir.path().join("out-native");
    let mn = go(std::slice::from_ref(&native), &out_n, &s).unwrap();

    // Same scenes, kinds, roles and frame counts; the stills' duplicate found.
    let summary = |m: &Manifest| -> Vec<(String, String, String, u64, u64)> {
        m.scenes
            .iter()
            .map(|e| (e.id.clone(), e.kind.as_str().to_owned(), e.role.as_str().to_owned(), e.frames, e.duplicates))
            .collect()
    };
    assert_eq!(summary(&mb), summary(&mn));
    let stills = mb.scenes.iter().find(|e| e.id == "bin-stills").unwrap();
    assert_eq!((stills.kind.as_str(), stills.frames, stills.duplicates), ("stills", 4, 1));
    assert!(mb.scenes.iter().filter(|e| e.kind == donkit_schemas::meta::SceneKind::Sequence).count() == 9);

    // The tables are the same bytes, whatever the payload family.
    let mut compared = 0;
    for o in mn.outputs.iter().filter(|o| o.path.starts_with("matches/") || o.path.starts_with("geometric/")) {
        let b = mb.outputs.iter().find(|x| x.path == o.path).unwrap_or_else(|| panic!("{} missing", o.path));
        assert_eq!(b.blake3, o.blake3, "{}", o.path);
        compared += 1;
    }
    assert_eq!(compared, 18, "9 sequence scenes × (matches, geometric)");
    assert_eq!(std::fs::read(out_b.join("folds.json")).unwrap(), std::fs::read(out_n.join("folds.json")).unwrap());

    // Exact truth through the lens model, over the eight fold scenes.
    let mut sc = Score::default();
    for sim in &sims[..8] {
        let before = (sc.n, sc.off_object);
        score(sim, &tables(&out_b.join(format!("matches/{}.npz", sim.spec.id))), 100, &mut sc);
        let off = 100.0 * (sc.off_object - before.1) as f64 / (sc.n - before.0) as f64;
        eprintln!("  {}: off objects {off:.2} %", sim.spec.id);
    }
    let (med, p99, n) = (sc.q(0.5), sc.q(0.99), sc.n);
    eprintln!(
        "rosbags bags, distorted lenses: {n} keypoints, median {med:.3} px, p99 {p99:.3} px, leak {:.3} %, off objects {:.3} %",
        100.0 * sc.leaks as f64 / n as f64,
        100.0 * sc.off_object as f64 / n as f64
    );
    assert_eq!(n, 8 * 20 * 100);
    assert!(med <= 0.25 && p99 <= 1.0, "median {med}, p99 {p99}");
    assert!(
        (sc.leaks as f64) < 0.005 * n as f64 && (sc.off_object as f64) <= 0.01 * n as f64,
        "leaks {}, off {}",
        sc.leaks,
        sc.off_object
    );

    // The distortion matters: the same tables scored by a pinhole without it are off.
    let mut pinhole = c.clone();
    pinhole.wrist.intrinsics.distortion = Distortion::None;
    let sim0 = SimScene::new(&pinhole, &specs()[0]);
    let t0 = tables(&out_b.join("matches/wrist-00.npz"));
    let mut ignored = Vec::new();
    let (fb, uvb) = (t0["frame_b"].to_f64(), t0["uv_b"].to_f64());
    let k_true = &sims[0].truth(0).intrinsics;
    for p in 0..fb.len() {
        for j in 0..100 {
            let b = &uvb[(p * 100 + j) * 2..(p * 100 + j) * 2 + 2];
            if b[0].is_nan() {
                continue;
            }
            let ray = k_true.ray(b[0], b[1]).unwrap();
            let pin = sim0.truth(0).intrinsics.project([ray[0], ray[1], 1.0]).unwrap();
            ignored.push(((pin[0] - b[0]).powi(2) + (pin[1] - b[1]).powi(2)).sqrt());
        }
    }
    ignored.sort_by(f64::total_cmp);
    let worst = ignored[ignored.len() - 1];
    eprintln!("ignoring the lens model would move keypoints by up to {worst:.2} px");
    assert!(worst > 2.0, "the test lens is too weak to tell: {worst}");
}

/// A bag directory of CDR messages written here (for bad input).
struct Bag {
    dir: PathBuf,
    w: mcap::Writer<std::io::BufWriter<std::fs::File>>,
    channels: BTreeMap<String, u16>,
}

impl Bag {
    fn new(root: &Path, name: &str) -> Self {
        let dir = root.join(name);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(
            dir.join("metadata.yaml"),
            format!(
                "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n  relative_file_paths:\n  - {name}_0.mcap\n"
            ),
        )
        .unwrap();
        let f = std::io::BufWriter::new(std::fs::File::create(dir.join(format!("{name}_0.mcap"))).unwrap());
        let w = mcap::WriteOptions::new().profile(ros2::PROFILE_ROS2).create(f).unwrap();
        Self { dir, w, channels: BTreeMap::new() }
    }
    fn write(&mut self, topic: &str, ty: ros2::Ros2Type, t_ns: u64, data: &[u8]) {
        if !self.channels.contains_key(topic) {
            let sid = self.w.add_schema(ty.name(), ros2::SCHEMA_ROS2MSG, b"").unwrap();
            let id = self.w.add_channel(sid, topic, ros2::MCAP_CDR, &BTreeMap::new()).unwrap();
            self.channels.insert(topic.to_owned(), id);
        }
        let h = mcap::records::MessageHeader {
            channel_id: self.channels[topic],
            sequence: 0,
            log_time: t_ns,
            publish_time: t_ns,
        };
        self.w.write_to_known_channel(&h, data).unwrap();
    }
    fn finish(mut self) -> PathBuf {
        self.w.finish().unwrap();
        self.dir
    }
}

fn image_cdr(stamp_ns: u64, frame: &str, enc: &str, w: u32, h: u32, bpp: u32, data: &[u8]) -> Vec<u8> {
    let mut c = CdrWriter::new();
    c.header(stamp_ns, frame).u32(h).u32(w).string(enc).u8(0).u32(w * bpp).bytes(data);
    c.finish()
}

fn info_cdr(stamp_ns: u64, frame: &str, model: &str, d: &[f64]) -> Vec<u8> {
    let mut cal = Intrinsics::new(4, 3, 4.0, 4.0, 1.5, 1.0).to_calibration(frame, stamp_ns);
    cal.distortion_model = model.into();
    cal.d = d.to_vec();
    ros2::encode_camera_info(&cal)
}

fn expect_error(bag: &Path, out: &Path, s: &ShardSettings) -> String {
    let e = go(&[bag.to_owned()], out, s).unwrap_err();
    assert!(!out.join("manifest.json").exists(), "no manifest after: {e}");
    e
}

#[test]
fn bad_bags_are_clear_errors_naming_file_and_topic() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let s = ShardSettings { pairs: Pairs::Fixed(1), correspondences: 8, ..ShardSettings::default() };
    let rgb = vec![128u8; 4 * 3 * 3];

    // Topics that match nothing: the error lists what the bag has.
    let mut b = Bag::new(dir.path(), "odd");
    b.write("/cam0/rgb", ros2::Ros2Type::Image, 1, &image_cdr(1, "f", "rgb8", 4, 3, 3, &rgb));
    b.write("/cam0/info", ros2::Ros2Type::CameraInfo, 1, &info_cdr(1, "f", "plumb_bob", &[0.0; 5]));
    let odd = b.finish();
    let e = expect_error(&odd, &out, &s);
    assert!(e.contains("odd_0.mcap") && e.contains("no colour image topic"), "{e}");
    assert!(e.contains("/cam0/rgb (`cdr` `sensor_msgs/msg/Image`)") && e.contains("/cam0/info"), "{e}");
    // … and naming the topics makes it a stills scene of one frame.
    let mut named = s.clone();
    named.topics.color = Some("/cam0/rgb".into());
    named.topics.camera_info = Some("/cam0/info".into());
    let m = go(std::slice::from_ref(&odd), &out, &named).unwrap();
    assert_eq!((m.scenes[0].id.as_str(), m.scenes[0].kind.as_str(), m.scenes[0].frames), ("odd", "stills", 1));
    std::fs::remove_dir_all(&out).unwrap();

    // A CameraInfo with an unknown lens model.
    let mut b = Bag::new(dir.path(), "fisheye");
    b.write("/color/image_color", ros2::Ros2Type::Image, 1, &image_cdr(1, "z", "rgb8", 4, 3, 3, &rgb));
    b.write(
        "/color/camera_info",
        ros2::Ros2Type::CameraInfo,
        1,
        &info_cdr(1, "z", "equidistant", &[0.1, 0.0, 0.0, 0.0]),
    );
    let e = expect_error(&b.finish(), &out, &s);
    assert!(e.contains("fisheye_0.mcap") && e.contains("topic /color/camera_info"), "{e}");
    assert!(e.contains("unknown model `equidistant`"), "{e}");

    // 32FC1 depth that is all NaN.
    let mut b = Bag::new(dir.path(), "nan");
    let nan: Vec<u8> = (0..12).flat_map(|_| f32::NAN.to_le_bytes()).collect();
    for t in 1..3u64 {
        b.write("/color/image_color", ros2::Ros2Type::Image, t, &image_cdr(t, "z", "rgb8", 4, 3, 3, &[t as u8; 36]));
        b.write("/depth/image", ros2::Ros2Type::Image, t, &image_cdr(t, "z", "32FC1", 4, 3, 4, &nan));
    }
    let e = expect_error(&b.finish(), &out, &s);
    assert!(e.contains("nan_0.mcap") && e.contains("topic /depth/image") && e.contains("no valid depth"), "{e}");

    // An image whose step × height disagrees with its data; a truncated CDR buffer.
    let mut b = Bag::new(dir.path(), "short");
    b.write("/color/image_color", ros2::Ros2Type::Image, 1, &image_cdr(1, "z", "rgb8", 4, 3, 3, &rgb[..30]));
    let e = expect_error(&b.finish(), &out, &s);
    assert!(e.contains("short_0.mcap") && e.contains("topic /color/image_color") && e.contains("data"), "{e}");
    let mut b = Bag::new(dir.path(), "cut");
    let full = image_cdr(1, "z", "rgb8", 4, 3, 3, &rgb);
    b.write("/color/image_color", ros2::Ros2Type::Image, 1, &full[..full.len() - 7]);
    let e = expect_error(&b.finish(), &out, &s);
    assert!(e.contains("cut_0.mcap") && e.contains("field `data`") && e.contains("truncated"), "{e}");

    // A truncated bag file (a recorder killed mid-write).
    let mut b = Bag::new(dir.path(), "killed");
    for t in 1..40u64 {
        b.write("/color/image_color", ros2::Ros2Type::Image, t, &image_cdr(t, "z", "rgb8", 4, 3, 3, &[t as u8; 36]));
    }
    let killed = b.finish();
    let f = killed.join("killed_0.mcap");
    let len = std::fs::metadata(&f).unwrap().len();
    let bytes = std::fs::read(&f).unwrap();
    std::fs::write(&f, &bytes[..(len / 2) as usize]).unwrap();
    let e = expect_error(&killed, &out, &s);
    assert!(e.contains("killed_0.mcap") && e.contains("truncated"), "{e}");

    // A bag in sqlite3 storage.
    let lite = dir.path().join("lite");
    std::fs::create_dir_all(&lite).unwrap();
    std::fs::write(lite.join("metadata.yaml"), "rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n")
        .unwrap();
    let e = expect_error(&lite, &out, &s);
    assert!(e.contains("lite/metadata.yaml") && e.contains("ros2 bag convert"), "{e}");

    // Two bags recorded with the same `-o` name in different places.
    for run in ["run1", "run2"] {
        let mut b = Bag::new(&dir.path().join(run), "bag");
        b.write("/color/image_color", ros2::Ros2Type::Image, 1, &image_cdr(1, "z", "rgb8", 4, 3, 3, &rgb));
        b.finish();
    }
    let e = go(&[dir.path().join("run1"), dir.path().join("run2")], &out, &s).unwrap_err();
    assert!(e.contains("scene `bag` part 0 would also come from") && e.contains("--scenes"), "{e}");
    assert!(!out.join("manifest.json").exists());

    // A bag compressed by rosbag2 itself (per message).
    let mut b = Bag::new(dir.path(), "zipped");
    b.write("/color/image_color", ros2::Ros2Type::Image, 1, &image_cdr(1, "z", "rgb8", 4, 3, 3, &rgb));
    let zipped = b.finish();
    std::fs::write(
        zipped.join("metadata.yaml"),
        "rosbag2_bagfile_information:\n  compression_format: zstd\n  compression_mode: MESSAGE\n  storage_identifier: mcap\n",
    )
    .unwrap();
    let e = expect_error(&zipped, &out, &s);
    assert!(e.contains("zipped/metadata.yaml") && e.contains("compression_mode MESSAGE"), "{e}");

    // A scene map entry that matches no input.
    let map = dir.path().join("map.toml");
    std::fs::write(&map, "[[scene]]\ninput = \"no-such-bag\"\nrole = \"holdout\"\n").unwrap();
    let mut sm = named.clone();
    sm.scene_map = Some(load_scene_map(&map).unwrap());
    let e = expect_error(&odd, &out, &sm);
    assert!(e.contains("`no-such-bag` match no input"), "{e}");
}

#[test]
fn a_bags_file_list_never_leads_outside_its_directory() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let s = ShardSettings { pairs: Pairs::Fixed(1), correspondences: 8, ..ShardSettings::default() };
    let rgb = vec![128u8; 4 * 3 * 3];
    // A real recording outside the bag that a listed path could reach.
    let mut b = Bag::new(dir.path(), "outside");
    b.write("/color/image_color", ros2::Ros2Type::Image, 1, &image_cdr(1, "z", "rgb8", 4, 3, 3, &rgb));
    let outside = b.finish();
    let bag = dir.path().join("evil");
    std::fs::create_dir_all(&bag).unwrap();
    let listed = |name: &str| {
        std::fs::write(
            bag.join("metadata.yaml"),
            format!("rosbag2_bagfile_information:\n  storage_identifier: mcap\n  relative_file_paths:\n  - {name}\n"),
        )
        .unwrap();
        expect_error(&bag, &out, &s)
    };
    for name in ["../../etc/passwd", "../outside/outside_0.mcap", "/etc/passwd", "sub/../../outside/outside_0.mcap"] {
        let e = listed(name);
        assert!(e.contains("evil/metadata.yaml") && e.contains(name) && e.contains("inside the bag"), "{name}: {e}");
    }
    // A symbolic link inside that resolves outside.
    std::os::unix::fs::symlink(outside.join("outside_0.mcap"), bag.join("evil_0.mcap")).unwrap();
    let e = listed("evil_0.mcap");
    assert!(e.contains("resolves to") && e.contains("outside the bag"), "{e}");
    assert!(!out.exists() || std::fs::read_dir(&out).unwrap().next().is_none(), "nothing written");
}
