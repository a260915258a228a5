//! The simulator's MCAP files follow the recording conventions and carry
//! exactly what the simulator rendered: read back with the `mcap` crate and
//! with the independent Python readers.

use donkit_schemas::calib::Intrinsics;
use donkit_schemas::geom::Pose;
use donkit_schemas::image::RawImageView;
use donkit_schemas::msg::{self, FrameTransforms, MessageKind, RawImage};
use donkit_sim::cell::{CellSettings, SceneSpec, SimScene};
use donkit_sim::mcap_out::{write_scene, McapOptions};
use donkit_sim::motion::PathKind;
use donkit_tests::{first_record_name, read_mcap, run_python};

fn small_settings() -> CellSettings {
    let mut s = CellSettings::default();
    s.wrist.intrinsics = Intrinsics::new(160, 120, 150.0, 151.0, 81.3, 58.9);
    s.bin.intrinsics = Intrinsics::new(162, 100, 148.0, 148.0, 80.6, 50.1);
    s
}

#[test]
fn sequence_file_holds_exactly_what_was_rendered() {
    let dir = tempfile::tempdir().unwrap();
    let settings = small_settings();
    let sim = SimScene::new(&settings, &SceneSpec::sequence("seq-a", PathKind::Orbit, 8, 3));
    let path = dir.path().join("seq-a.mcap");
    let summary =
        write_scene(&sim, &path, McapOptions { compression: Some(mcap::Compression::Lz4), chunk_size: 1 << 16 })
            .unwrap();
    assert!(!dir.path().join("seq-a.mcap.part").exists(), "temporary file renamed away");
    assert_eq!(first_record_name(&path).as_deref(), Some("scene"), "scene record right after the header");

    let (msgs, meta) = read_mcap(&path);
    assert_eq!(meta["scene"]["id"], "seq-a");
    assert_eq!(meta["scene"]["kind"], "sequence");
    assert_eq!(meta["scene"]["role"], "fold");
    assert_eq!(msgs.len() as u64, summary.messages.values().sum::<u64>());
    assert!(msgs.iter().all(|m| m.encoding == "protobuf" && m.schema.starts_with("foxglove.")));

    // Colour and depth are byte-for-byte / unit-for-unit what the renderer made.
    let colors: Vec<_> = msgs.iter().filter(|m| m.topic == "/wrist_camera/color/image").collect();
    let depths: Vec<_> = msgs.iter().filter(|m| m.topic == "/wrist_camera/depth/image").collect();
    assert_eq!((colors.len(), depths.len()), (8, 8));
    for i in 0..8u32 {
        let truth = sim.truth(i);
        let c: RawImage = msg::decode(MessageKind::RawImage, &colors[i as usize].data).unwrap();
        assert_eq!(colors[i as usize].publish_time, truth.stamp_ns);
        let view = RawImageView::new(&c).unwrap();
        assert_eq!(view.to_rgb8(), truth.frame.rgb);
        let d: RawImage = msg::decode(MessageKind::RawImage, &depths[i as usize].data).unwrap();
        let dv = RawImageView::new(&d).unwrap().require_depth().unwrap();
        let mut checked = 0;
        for v in (0..120).step_by(7) {
            for u in (0..160).step_by(5) {
                let z = truth.frame.depth_m[(v * 160 + u) as usize];
                if let Some(zm) = dv.depth_m(u, v) {
                    // Millimetre rounding only: a unit mix-up would be off by 1000x.
                    assert!((f64::from(zm) - z).abs() <= 0.0005 + 1e-6, "{zm} vs {z}");
                    checked += 1;
                }
            }
        }
        assert!(checked > 100);
    }

    // The camera pose recovered through the transform tree in the file
    // (world→base static, base→flange dynamic, flange→camera static) agrees
    // with the exact pose at a frame that falls on a tf sample grid point
    // bracket (interpolation error of a smooth path over 10 ms is < 1e-5 m).
    let statics: FrameTransforms =
        msg::decode(MessageKind::FrameTransforms, &msgs.iter().find(|m| m.topic == "/tf_static").unwrap().data)
            .unwrap();
    let find = |child: &str| statics.transforms.iter().find(|t| t.child_frame_id == child).unwrap();
    let world_from_base = Pose::from_frame_transform(find("robot_base"));
    let flange_from_cam = Pose::from_frame_transform(find("wrist_camera_color_optical_frame"));
    let tf: Vec<(u64, Pose)> = msgs
        .iter()
        .filter(|m| m.topic == "/tf")
        .map(|m| {
            let t: FrameTransforms = msg::decode(MessageKind::FrameTransforms, &m.data).unwrap();
            (m.publish_time, Pose::from_frame_transform(&t.transforms[0]))
        })
        .collect();
    for i in 0..8u32 {
        let truth = sim.truth(i);
        let k = tf.iter().rposition(|(s, _)| *s <= truth.stamp_ns).unwrap();
        let (s0, p0) = tf[k];
        let (s1, p1) = tf[k + 1];
        let a = (truth.stamp_ns - s0) as f64 / (s1 - s0) as f64;
        let base_from_flange = p0.interpolate(&p1, a);
        let cam = world_from_base * base_from_flange * flange_from_cam;
        let x = [0.05, -0.02, 0.4];
        let (p, q) = (cam.transform_point(x), truth.world_from_camera.transform_point(x));
        let err = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
        assert!(err < 1e-5, "frame {i}: pose through the tree is off by {err} m");
        let wrong = flange_from_cam * base_from_flange * world_from_base;
        let w = wrong.transform_point(x);
        assert!(((w[0] - q[0]).powi(2) + (w[1] - q[1]).powi(2) + (w[2] - q[2]).powi(2)).sqrt() > 1e-2);
    }
}

#[test]
fn python_readers_decode_every_message_at_the_declared_sizes() {
    let dir = tempfile::tempdir().unwrap();
    let mut settings = small_settings();
    let seq = SimScene::new(&settings, &SceneSpec::sequence("seq-b", PathKind::Twist, 5, 4));
    let mut spec = SceneSpec::stills("stills-b", 4, 5);
    spec.repeat_every = 3;
    let stills = SimScene::new(&settings, &spec);
    settings.compress_stills = true;
    let stills_png = SimScene::new(&settings, &SceneSpec::stills("stills-png", 2, 6));
    let mut paths = Vec::new();
    for (sim, name, comp) in [
        (&seq, "seq-b.mcap", Some(mcap::Compression::Zstd)),
        (&stills, "stills-b.mcap", Some(mcap::Compression::Lz4)),
        (&stills_png, "stills-png.mcap", None),
    ] {
        let p = dir.path().join(name);
        write_scene(sim, &p, McapOptions { compression: comp, chunk_size: 1 << 18 }).unwrap();
        paths.push(p);
    }
    let refs: Vec<&std::path::Path> = paths.iter().map(std::path::PathBuf::as_path).collect();
    let report = run_python("check_mcap.py", &refs);
    for p in &paths {
        let (msgs, _) = read_mcap(p);
        let r = &report[p.to_str().unwrap()];
        assert_eq!(r["messages"].as_u64().unwrap(), msgs.len() as u64, "{}", p.display());
        assert_eq!(r["metadata"]["scene"]["id"], p.file_stem().unwrap().to_str().unwrap());
    }
    let seq_r = &report[paths[0].to_str().unwrap()]["topics"];
    assert_eq!(seq_r["/wrist_camera/color/image"]["sizes"], serde_json::json!([[160, 120, "rgb8"]]));
    assert_eq!(seq_r["/wrist_camera/depth/image"]["sizes"], serde_json::json!([[160, 120, "16UC1"]]));
    assert_eq!(seq_r["/wrist_camera/color/image"]["count"], 5);
    let st = &report[paths[1].to_str().unwrap()]["topics"];
    assert_eq!(st["/bin_camera/color/image"]["count"], 6, "4 configurations + repeats of 0 and 3");
    assert_eq!(st["/bin_camera/depth/image"]["sizes"], serde_json::json!([[162, 100, "32FC1"]]));
    assert_eq!(st["/bin_camera/trigger"]["encoding"], "json");
    let shas = st["/bin_camera/color/image"]["sha256"].as_array().unwrap();
    assert_eq!(shas[0], shas[1], "the repeated still is an exact duplicate");
    let png = &report[paths[2].to_str().unwrap()]["topics"]["/bin_camera/color/image"];
    assert_eq!(png["schema"], "foxglove.CompressedImage");
    assert_eq!(png["sizes"], serde_json::json!([[162, 100, "png"]]));
}
