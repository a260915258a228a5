//! The geometric tables on real RGB-D sequences (`../shared/data`: the
//! Redwood / ICL-NUIM living room with exact poses, and real Kinect-style
//! frames with approximate poses and ~30 % depth holes), converted here into
//! recordings in our conventions (recording.md): colours at ground-truth
//! matches agree far better than at shuffled pairs.

use donkit_format::npy::{parse_npz, Array};
use donkit_preprocess::dataset::{run, RunOptions};
use donkit_preprocess::settings::{Pairs, ShardSettings};
use donkit_schemas::calib::Intrinsics;
use donkit_schemas::geom::{Pose, Quat};
use donkit_schemas::meta::{SceneId, SceneKind, SceneRecord, SCENE_RECORD};
use donkit_schemas::msg::{self, MessageKind};
use donkit_schemas::topics::{CameraTopics, TF};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The shared sequences: `$DONKIT_SHARED_DATA`, else `../shared/data` next
/// to the repository, else `/work/shared/data`. `None` (the test says it is
/// skipped) when none exists.
fn data() -> Option<PathBuf> {
    let candidates = [
        std::env::var_os("DONKIT_SHARED_DATA").map(PathBuf::from),
        Some(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data")),
        Some(PathBuf::from("/work/shared/data")),
    ];
    let found = candidates.into_iter().flatten().find(|p| p.join("redwood_rgbd").is_dir());
    if found.is_none() {
        eprintln!("skipped: the shared RGB-D sequences were not found (set DONKIT_SHARED_DATA)");
    }
    found
}

/// One registered RGB-D frame as the converters read it.
struct Frame {
    color: Vec<u8>,
    format: &'static str,
    depth_mm: Vec<u16>,
    width: u32,
    height: u32,
    world_from_camera: Pose,
}

/// Write a sequence recording: colour (passed through compressed), 16UC1
/// depth, the calibration, and the camera pose on /tf at each image stamp.
fn write_recording(
    path: &Path,
    id: &str,
    k: &Intrinsics,
    frames: &[Frame],
    d: &[f64],
    extra_tf: &[msg::FrameTransform],
) {
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(path).unwrap())).unwrap();
    let record = SceneRecord::new(SceneId::parse(id).unwrap(), SceneKind::Sequence);
    w.write_metadata(&mcap::records::Metadata { name: SCENE_RECORD.into(), metadata: record.to_map() }).unwrap();
    let channel = |w: &mut mcap::Writer<_>, topic: &str, kind: MessageKind| {
        let s = kind.schema();
        let sid = w.add_schema(s.name, s.encoding, &s.data).unwrap();
        w.add_channel(sid, topic, "protobuf", &BTreeMap::new()).unwrap()
    };
    let cam = CameraTopics::new("wrist_camera");
    let frame_id = "wrist_camera_color_optical_frame";
    let c_img = channel(&mut w, &cam.color_image(), MessageKind::CompressedImage);
    let c_depth = channel(&mut w, &cam.depth_image(), MessageKind::RawImage);
    let c_info = channel(&mut w, &cam.color_info(), MessageKind::CameraCalibration);
    let c_tf = channel(&mut w, TF, MessageKind::FrameTransforms);
    let put = |w: &mut mcap::Writer<_>, ch: u16, seq: u32, t: u64, data: &[u8]| {
        w.write_to_known_channel(
            &mcap::records::MessageHeader { channel_id: ch, sequence: seq, log_time: t, publish_time: t },
            data,
        )
        .unwrap();
    };
    let t0 = 1_000_000_000u64;
    let mut cal = k.to_calibration(frame_id, t0);
    if !d.is_empty() {
        // A lens model that is not implemented (plumb_bob and rational_polynomial are).
        cal.d = d.to_vec();
        cal.distortion_model = "equidistant".into();
    }
    put(&mut w, c_info, 0, t0, &msg::encode(&cal));
    for (i, f) in frames.iter().enumerate() {
        let t = t0 + 100_000_000 * (i as u64 + 1);
        let stamp = Some(donkit_schemas::timestamp_from_ns(t));
        let mut transforms = vec![f.world_from_camera.to_frame_transform("world", frame_id, t)];
        transforms.extend(extra_tf.iter().cloned());
        let tf = msg::FrameTransforms { transforms };
        put(&mut w, c_tf, i as u32, t, &msg::encode(&tf));
        let img = msg::CompressedImage {
            timestamp: stamp,
            frame_id: frame_id.into(),
            data: f.color.clone().into(),
            format: f.format.into(),
        };
        put(&mut w, c_img, i as u32, t, &msg::encode(&img));
        let depth = msg::RawImage {
            timestamp: stamp,
            frame_id: frame_id.into(),
            width: f.width,
            height: f.height,
            encoding: "16UC1".into(),
            step: f.width * 2,
            data: f.depth_mm.iter().flat_map(|d| d.to_le_bytes()).collect::<Vec<u8>>().into(),
        };
        put(&mut w, c_depth, i as u32, t, &msg::encode(&depth));
    }
    w.finish().unwrap();
}

/// Redwood: JPEG colour, 16-bit PNG depth in mm, K from camera_primesense.json
/// (column-major), trajectory.log with camera-to-world 4×4 per frame.
fn redwood(data: &Path) -> (Intrinsics, Vec<Frame>) {
    let dir = data.join("redwood_rgbd");
    let cam: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("camera_primesense.json")).unwrap()).unwrap();
    let m: Vec<f64> = cam["intrinsic_matrix"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    let (w, h) = (cam["width"].as_u64().unwrap() as u32, cam["height"].as_u64().unwrap() as u32);
    let k = Intrinsics::new(w, h, m[0], m[4], m[6], m[7]);
    let log = std::fs::read_to_string(dir.join("trajectory.log")).unwrap();
    let lines: Vec<&str> = log.lines().filter(|l| !l.trim().is_empty()).collect();
    let frames = (0..5)
        .map(|i| {
            let rows: Vec<Vec<f64>> = lines[i * 5 + 1..i * 5 + 5]
                .iter()
                .map(|l| l.split_whitespace().map(|x| x.parse().unwrap()).collect())
                .collect();
            let mut m4 = [[0.0; 4]; 4];
            for r in 0..4 {
                for c in 0..4 {
                    m4[r][c] = rows[r][c];
                }
            }
            let depth = image::open(dir.join(format!("depth/{i:05}.png"))).unwrap().into_luma16().into_raw();
            Frame {
                color: std::fs::read(dir.join(format!("color/{i:05}.jpg"))).unwrap(),
                format: "jpeg",
                depth_mm: depth,
                width: w,
                height: h,
                world_from_camera: Pose::from_matrix(&m4),
            }
        })
        .collect();
    (k, frames)
}

/// Kinect (slambook2 ch5): PNG colour, big-endian 16-bit PGM depth in mm,
/// pose.txt "tx ty tz qx qy qz qw" camera-to-world.
fn kinect(data: &Path) -> (Intrinsics, Vec<Frame>) {
    let dir = data.join("kinect_rgbd");
    let k = Intrinsics::new(640, 480, 518.0, 519.0, 325.5, 253.5);
    let poses = std::fs::read_to_string(dir.join("pose.txt")).unwrap();
    let frames = poses
        .lines()
        .filter(|l| !l.trim().is_empty())
        .enumerate()
        .map(|(i, l)| {
            let v: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            let pose = Pose::new(Quat { w: v[6], x: v[3], y: v[4], z: v[5] }.normalized(), [v[0], v[1], v[2]]);
            let pgm = std::fs::read(dir.join(format!("depth/{}.pgm", i + 1))).unwrap();
            // Header "P5 <w> <h> <max>" then one whitespace byte, then big-endian samples.
            let mut fields = 0;
            let mut pos = 0;
            while fields < 4 {
                while pgm[pos].is_ascii_whitespace() {
                    pos += 1;
                }
                while !pgm[pos].is_ascii_whitespace() {
                    pos += 1;
                }
                fields += 1;
            }
            let body = &pgm[pos + 1..];
            assert_eq!(body.len(), 640 * 480 * 2);
            Frame {
                color: std::fs::read(dir.join(format!("color/{}.png", i + 1))).unwrap(),
                format: "png",
                depth_mm: body.chunks_exact(2).map(|c| u16::from_be_bytes([c[0], c[1]])).collect(),
                width: 640,
                height: 480,
                world_from_camera: pose,
            }
        })
        .collect();
    (k, frames)
}

fn rgb(frame: &Frame) -> image::RgbImage {
    image::load_from_memory(&frame.color).unwrap().into_rgb8()
}

fn bilinear(img: &image::RgbImage, u: f64, v: f64) -> [f64; 3] {
    let (x0, y0) = (u.floor() as u32, v.floor() as u32);
    let (x1, y1) = ((x0 + 1).min(img.width() - 1), (y0 + 1).min(img.height() - 1));
    let (fx, fy) = (u - f64::from(x0), v - f64::from(y0));
    let p = |x, y| img.get_pixel(x, y).0.map(f64::from);
    let (a, b, c, d) = (p(x0, y0), p(x1, y0), p(x0, y1), p(x1, y1));
    std::array::from_fn(|i| (a[i] * (1.0 - fx) + b[i] * fx) * (1.0 - fy) + (c[i] * (1.0 - fx) + d[i] * fx) * fy)
}

/// Mean absolute colour difference at the table's matches, and at the same
/// keypoints of A against the matches of other keypoints (shuffled).
fn colour_agreement(frames: &[Frame], t: &BTreeMap<String, Array>, per_pair: usize) -> (f64, f64, usize) {
    let imgs: Vec<image::RgbImage> = frames.iter().map(rgb).collect();
    let (fa, fb, uva, uvb) = (t["frame_a"].to_f64(), t["frame_b"].to_f64(), t["uv_a"].to_f64(), t["uv_b"].to_f64());
    let (mut good, mut shuffled, mut n) = (0.0, 0.0, 0usize);
    for p in 0..fa.len() {
        let (ia, ib) = (&imgs[fa[p] as usize], &imgs[fb[p] as usize]);
        let rows: Vec<usize> = (0..per_pair).filter(|&j| !uvb[(p * per_pair + j) * 2].is_nan()).collect();
        for (r, &j) in rows.iter().enumerate() {
            let o = (p * per_pair + j) * 2;
            let ca = bilinear(ia, uva[o], uva[o + 1]);
            let cb = bilinear(ib, uvb[o], uvb[o + 1]);
            // A different match of the same pair (a fixed derangement of the rows).
            let s = (p * per_pair + rows[(r + rows.len() / 2) % rows.len()]) * 2;
            let cs = bilinear(ib, uvb[s], uvb[s + 1]);
            good += (0..3).map(|i| (ca[i] - cb[i]).abs()).sum::<f64>() / 3.0;
            shuffled += (0..3).map(|i| (ca[i] - cs[i]).abs()).sum::<f64>() / 3.0;
            n += 1;
        }
    }
    (good / n as f64, shuffled / n as f64, n)
}

fn check(id: &str, k: &Intrinsics, frames: &[Frame], tolerance: donkit_preprocess::geometric::Tolerance) {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    write_recording(&rec.join(format!("{id}.mcap")), id, k, frames, &[], &[]);
    let mut s = ShardSettings { pairs: Pairs::Fixed(1), correspondences: 64, ..ShardSettings::default() };
    s.tables.tolerance = tolerance;
    s.tables.min_baseline_m = 0.0;
    s.tables.min_rotation_deg = 0.0;
    s.tables.geometric_pairs = 20;
    s.tables.geometric_correspondences = 1000;
    s.tables.match_pairs = 20;
    let out = dir.path().join("out");
    let m = run(&RunOptions { inputs: vec![rec], output: out.clone(), settings: s, progress: false }).unwrap();
    let e = &m.scenes[0];
    assert_eq!(e.table_frames, 5, "{:?}", e.left_out);
    let g: BTreeMap<String, Array> =
        parse_npz(&std::fs::read(out.join(format!("geometric/{id}.npz"))).unwrap()).unwrap().into_iter().collect();
    let (good, shuffled, n) = colour_agreement(frames, &g, 1000);
    eprintln!("{id} geometric: {n} matches, colour difference {good:.1} vs shuffled {shuffled:.1} (levels)");
    assert!(n > 2000, "{id}: {n} matches");
    assert!(good < 0.4 * shuffled, "{id}: {good} vs {shuffled}");
    let t: BTreeMap<String, Array> =
        parse_npz(&std::fs::read(out.join(format!("matches/{id}.npz"))).unwrap()).unwrap().into_iter().collect();
    let (good, shuffled, n) = colour_agreement(frames, &t, 200);
    eprintln!("{id} matches: {n} keypoints, colour difference {good:.1} vs shuffled {shuffled:.1} (levels)");
    assert!(n >= 200 * 10, "{id}: {n} keypoints");
    assert!(good < 0.4 * shuffled, "{id}: {good} vs {shuffled}");
}

#[test]
fn redwood_living_room_colours_agree_at_matches() {
    let Some(d) = data() else { return };
    let (k, frames) = redwood(&d);
    check("redwood", &k, &frames, donkit_preprocess::geometric::Tolerance::default());
}

#[test]
fn kinect_colours_agree_at_matches() {
    let Some(d) = data() else { return };
    let (k, frames) = kinect(&d);
    // A real structured-light sensor with approximate poses: a looser tolerance.
    check("kinect", &k, &frames, donkit_preprocess::geometric::Tolerance { t0_m: 0.02, k_per_m: 0.01 });
}

#[test]
fn unknown_lens_models_or_mismatched_calibrations_are_clear_errors_naming_file_and_frame() {
    let Some(d) = data() else { return };
    let (k, frames) = redwood(&d);
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    let out = dir.path().join("out");
    let s = ShardSettings { pairs: Pairs::Fixed(1), correspondences: 16, ..ShardSettings::default() };
    let go =
        || run(&RunOptions { inputs: vec![rec.clone()], output: out.clone(), settings: s.clone(), progress: false });
    write_recording(&rec.join("redwood.mcap"), "redwood", &k, &frames[..2], &[0.1, 0.0, 0.0, 0.0], &[]);
    let e = go().unwrap_err().to_string();
    assert!(e.contains("redwood.mcap") && e.contains("/wrist_camera/color/camera_info"), "{e}");
    assert!(e.contains("unknown model `equidistant`"), "{e}");
    assert!(!out.join("manifest.json").exists(), "nothing is marked complete");
    // K for another image size.
    let small = Intrinsics::new(320, 240, 262.5, 262.5, 159.5, 119.5);
    write_recording(&rec.join("redwood.mcap"), "redwood", &small, &frames[..2], &[], &[]);
    let e = go().unwrap_err().to_string();
    assert!(e.contains("is for 320x240 images but the image is 640x480") && e.contains("frame 0"), "{e}");
    // A transform tree with two roots and no world frame set (geometry.md: an error).
    let marker = Pose::new(Quat::IDENTITY, [0.0, 0.0, 1.0]).to_frame_transform("map", "marker", 1);
    write_recording(&rec.join("redwood.mcap"), "redwood", &k, &frames[..2], &[], &[marker]);
    let e = go().unwrap_err().to_string();
    assert!(e.contains("redwood.mcap") && e.contains("world_frame") && e.to_lowercase().contains("root"), "{e}");
}
