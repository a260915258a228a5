//! Depth that is not registered to colour, through the whole pipeline, on
//! the simulated cell's RealSense-like wrist camera: its depth sensor is a
//! camera of its own (424×240 with a 90° lens against 320×240 colour,
//! 14.7 mm beside it and 0.6° off, as a D435's stereo module scaled by
//! half), published as realsense-ros without alignment does
//! (`…/depth/image_rect_raw`, its own camera_info, the extrinsic on
//! `/tf_static`) and written as the RealSense Viewer's ROS 1 bag (by
//! `make_ros_bags.py --librealsense` through `rosbags`).
//!
//! Held to the exact truth: the shards' depth (registered by the scan)
//! against the colour camera's exact depth, and the geometric tables built
//! from it against the exact correspondences (median ≤ 0.25 px, p99 ≤ 1
//! px, occlusion leaks ≤ 0.1 %), as for registered input.

use donkit_format::manifest::Manifest;
use donkit_preprocess::dataset::{run, RunOptions};
use donkit_preprocess::settings::{Pairs, ShardSettings};
use donkit_sim::cell::{CellSettings, DepthSensor, SceneSpec, SimScene};
use donkit_sim::mcap_out::{write_scene, McapOptions};
use donkit_sim::motion::PathKind;
use donkit_tests::truth::{score_row, tables, visible_exactly, Score};
use std::path::{Path, PathBuf};

fn cell() -> CellSettings {
    let mut c = donkit_tests::cells::moving(donkit_tests::cells::qvga());
    c.wrist.depth_sensor = Some(DepthSensor::d435_like(c.wrist.intrinsics.width, "wrist_camera"));
    c
}

/// Every shard member of a dataset by name.
fn members(out: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let mut m = std::collections::BTreeMap::new();
    for e in std::fs::read_dir(out.join("shards")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_none_or(|x| x != "tar") {
            continue;
        }
        let b = std::fs::read(p).unwrap();
        for x in donkit_format::tar::TarReader::new(&b[..]) {
            let x = x.unwrap();
            m.insert(x.name, x.data);
        }
    }
    m
}

/// A `depth.npy` member in metres (NaN = none), with its shape.
fn depth_m(npy: &[u8]) -> (Vec<usize>, Vec<f64>) {
    let h = donkit_format::npy::parse_npy_header(npy, 0).unwrap();
    let body = &npy[h.data_start..h.data_start + h.data_len];
    let z = match h.dtype {
        donkit_format::npy::Dtype::U16 => body
            .chunks_exact(2)
            .map(|c| match u16::from_le_bytes([c[0], c[1]]) {
                0 => f64::NAN,
                v => f64::from(v) / 1000.0,
            })
            .collect(),
        donkit_format::npy::Dtype::F32 => {
            body.chunks_exact(4).map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]]))).collect()
        }
        other => panic!("depth dtype {other:?}"),
    };
    (h.shape, z)
}

/// Registration figures of one scene's shards against the exact truth:
/// (median |z − z_true| m, holes beyond the shadow, pixels > 2 cm off,
/// pixels compared).
fn figures(sim: &SimScene, out: &Path, scene: &str) -> (f64, usize, usize, usize) {
    let m = members(out);
    let (mut errs, mut holes, mut far) = (Vec::new(), 0, 0);
    for i in 0..sim.frame_count() {
        let key = donkit_format::layout::member_name(
            &donkit_format::layout::sample_key(scene, i as usize),
            donkit_format::layout::member::DEPTH,
        );
        let (shape, z) = depth_m(&m[&key]);
        let t = sim.truth(i);
        assert_eq!(shape, [t.frame.height as usize, t.frame.width as usize], "{key}: the colour camera's size");
        let sensor = sim.depth_truth(i);
        for (k, &tz) in t.frame.depth_m.iter().enumerate() {
            if !tz.is_finite() {
                continue;
            }
            if z[k].is_finite() {
                errs.push((z[k] - tz).abs());
                far += usize::from((z[k] - tz).abs() > 0.02);
            } else if visible_exactly(sim, &sensor, t.frame.world_xyz[k]) {
                holes += 1;
            }
        }
    }
    errs.sort_by(f64::total_cmp);
    (errs[errs.len() / 2], holes, far, errs.len())
}

fn check_figures(what: &str, (median, holes, far, n): (f64, usize, usize, usize), median_max_m: f64) {
    let (hole_pct, far_pct) = (100.0 * holes as f64 / n as f64, 100.0 * far as f64 / n as f64);
    println!(
        "{what}: {n} colour pixels with depth, median |z - z_true| {:.3} mm, holes beyond the shadow {hole_pct:.2} %, \
         > 2 cm off {far_pct:.3} %",
        median * 1e3
    );
    assert!(median <= median_max_m, "{what}: median {median}");
    // The target for pixels more than 2 cm off is 0.5 %; measured 0.32 %
    // (realsense-ros) and 0.38 % (the Viewer bag), holes 0.26–0.38 %.
    // With librealsense's square footprints filling every edge instead of
    // surfaces meeting halfway between the depth pixels, 0.43–0.51 % off
    // and 0.35–0.48 % holes; footprints reaching 0.4 instead of 0.5 depth
    // pixels toward an edge, 0.38–0.42 % off but 1.1–1.3 % holes.
    assert!(hole_pct <= 0.5 && far_pct <= 0.5, "{what}: holes {hole_pct} %, far {far_pct} %");
}

#[test]
fn unregistered_depth_is_registered_and_the_tables_pass_the_truth_checks() {
    let dir = tempfile::tempdir().unwrap();
    let (rec, out) = (dir.path().join("rec"), dir.path().join("out"));
    std::fs::create_dir_all(&rec).unwrap();
    let sim = SimScene::new(&cell(), &SceneSpec::sequence("orbit", PathKind::Orbit, 12, 21));
    write_scene(&sim, &rec.join("orbit.mcap"), McapOptions::default()).unwrap();
    let mut s = ShardSettings {
        seed: 3,
        pairs: Pairs::Fixed(1),
        correspondences: 64,
        samples_per_shard: 64,
        ..ShardSettings::default()
    };
    s.tables.match_pairs = 80;
    s.tables.geometric_pairs = 30;
    s.tables.geometric_correspondences = 500;
    let m = run(&RunOptions { inputs: vec![rec], output: out.clone(), settings: s, progress: false }).unwrap();
    let e = &m.scenes[0];
    assert_eq!((e.frames, e.no_depth, e.table_frames), (12, 0, 12), "every frame paired and usable");
    let [d] = e.depth_streams.as_slice() else { panic!("one depth stream recorded: {:?}", e.depth_streams) };
    assert!(d.registered && d.topic == "/wrist_camera/depth/image_rect_raw", "{d:?}");
    assert!(d.registration.contains("image_rect_raw") && d.registration.contains("424×240"), "{}", d.registration);
    assert_eq!(
        d.extrinsic_from.as_deref(),
        Some("transform tree: wrist_camera_color_optical_frame ← wrist_camera_depth_optical_frame")
    );
    let c = d.color_from_depth.unwrap();
    assert!((c[0] - 0.0147).abs() < 1e-9, "the extrinsic as the tree gives it: {c:?}");
    assert_eq!(d.depth_camera.as_ref().unwrap().width, 424);
    check_figures("realsense-ros, unaligned", figures(&sim, &out, "orbit"), 0.0005);

    // The match tables and geometric pairs from registered depth.
    let t = tables(&out.join("matches/orbit.npz"));
    let (fa, fb, uva, uvb) = (t["frame_a"].to_f64(), t["frame_b"].to_f64(), t["uv_a"].to_f64(), t["uv_b"].to_f64());
    let mut sc = Score { errs: Vec::new(), leaks: 0, off_object: 0, n: 0 };
    for p in 0..80 {
        let r = p * 400..p * 400 + 400;
        score_row(&sim, fa[p] as u32, fb[p] as u32, &uva[r.clone()], &uvb[r], &mut sc, true);
    }
    let (med, p99, leak) = (sc.q(0.5), sc.q(0.99), sc.leaks as f64 / sc.n as f64);
    println!(
        "matches from registered depth: {} keypoints, median {med:.3} px, p99 {p99:.3} px, leak {:.3} %",
        sc.n,
        leak * 100.0
    );
    assert!(med <= 0.25 && p99 <= 1.0 && leak <= 0.001, "median {med}, p99 {p99}, leak {leak}");
    let g = tables(&out.join("geometric/orbit.npz"));
    let count = g["count"].to_f64();
    let (ga, gb, gua, gub) = (g["frame_a"].to_f64(), g["frame_b"].to_f64(), g["uv_a"].to_f64(), g["uv_b"].to_f64());
    let mut gs = Score { errs: Vec::new(), leaks: 0, off_object: 0, n: 0 };
    for p in 0..30 {
        let n = count[p] as usize;
        let row = p * 1000;
        score_row(&sim, ga[p] as u32, gb[p] as u32, &gua[row..row + 2 * n], &gub[row..row + 2 * n], &mut gs, false);
    }
    let (gm, g99, gl) = (gs.q(0.5), gs.q(0.99), gs.leaks as f64 / gs.n as f64);
    println!(
        "geometric pairs from registered depth: {} correspondences, median {gm:.3} px, p99 {g99:.3} px, leak {:.3} %",
        gs.n,
        gl * 100.0
    );
    assert!(gs.n > 1000 && gm <= 0.25 && g99 <= 1.0 && gl <= 0.001, "median {gm}, p99 {g99}, leak {gl}");
    let report = donkit_dataset_tools::verify::verify(&out).unwrap();
    assert!(report.problems.is_empty(), "{:?}", report.problems);
}

/// The simulated recording as librealsense's ROS 1 bag (`flags` to
/// `make_ros_bags.py --librealsense`), and that bag through
/// `rosbags-convert` into rosbag2 MCAP.
fn librealsense_bags(dir: &Path, sim: &SimScene, flags: &[&str]) -> (PathBuf, PathBuf) {
    let (native, bags, converted) = (dir.join("native"), dir.join("bags"), dir.join("rosbag2"));
    std::fs::create_dir_all(&native).unwrap();
    let mcap = native.join(format!("{}.mcap", sim.spec.id));
    write_scene(sim, &mcap, McapOptions::default()).unwrap();
    let mut args: Vec<&Path> = vec![Path::new("--librealsense")];
    args.extend(flags.iter().map(Path::new));
    args.extend([bags.as_path(), mcap.as_path()]);
    let report = donkit_tests::run_python("make_ros_bags.py", &args);
    let id = sim.spec.id.as_str();
    assert_eq!(report[id]["/device_0/sensor_0/Depth_0/image/data"], sim.frame_count(), "{report}");
    donkit_tests::rosbags_convert(&bags.join(format!("{id}.bag")), &converted.join(id));
    (bags, converted)
}

#[test]
fn a_librealsense_bag_of_the_simulated_camera_is_registered_and_equals_its_rosbag2_conversion() {
    let dir = tempfile::tempdir().unwrap();
    let sim = SimScene::new(&cell(), &SceneSpec::sequence("d435", PathKind::Orbit, 6, 8));
    // Depth in 0.1 mm units (as a D405 records), 3 ms before its colour.
    let (bags, converted) = librealsense_bags(dir.path(), &sim, &["--depth-units=0.0001", "--depth-offset-ms=-3"]);
    let settings = ShardSettings {
        seed: 5,
        pairs: Pairs::Fixed(2),
        correspondences: 16,
        samples_per_shard: 4,
        depth_tolerance_ns: 5_000_000,
        ..ShardSettings::default()
    };
    let go = |input: &Path, out: &Path| -> Manifest {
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
    let e = &m1.scenes[0];
    assert_eq!(e.kind, donkit_schemas::meta::SceneKind::Stills, "no /tf: stills");
    assert_eq!(e.frames, 6);
    let [d] = e.depth_streams.as_slice() else { panic!("{:?}", e.depth_streams) };
    assert_eq!(
        (d.topic.as_str(), d.encoding.as_str(), d.unit_m, d.unit_from.as_str()),
        ("/device_0/sensor_0/Depth_0/image/data", "mono16", 0.0001, "/device_0/sensor_0/option/Depth Units/value"),
        "the unit taken from the recording is recorded"
    );
    assert!(d.registered, "{d:?}");
    assert_eq!(d.extrinsic_from.as_deref(), Some("/device_0/sensor_1/Color_0/tf/0"));
    assert_eq!(m2.scenes[0].depth_streams, m1.scenes[0].depth_streams);
    // Every frame has depth (3 ms within the 5 ms tolerance), registered, in metres.
    let shard = members(&out_1);
    for i in 0..6 {
        let key = donkit_format::layout::sample_key("d435", i);
        let meta: serde_json::Value = serde_json::from_slice(
            &shard[&donkit_format::layout::member_name(&key, donkit_format::layout::member::META)],
        )
        .unwrap();
        assert_eq!(meta["depth_unit"], "m", "{key}: 0.1 mm units stored as metres, not rescaled silently");
    }
    check_figures("librealsense bag", figures(&sim, &out_1, "d435"), 0.0005);
    // The same bytes from the ROS 1 bag and its rosbag2 conversion.
    let (b1, b2) = (donkit_tests::dataset_bytes(&out_1), donkit_tests::dataset_bytes(&out_2));
    assert_eq!(b1.keys().collect::<Vec<_>>(), b2.keys().collect::<Vec<_>>());
    for (p, b) in &b1 {
        assert!(b == &b2[p], "{p} differs between the ROS 1 bag and its rosbag2 conversion");
    }
    // Without the tolerance, no frame pairs, and the note says by how much.
    let strict = ShardSettings { depth_tolerance_ns: 0, ..settings.clone() };
    let m = run(&RunOptions {
        inputs: vec![bags.clone()],
        output: dir.path().join("strict"),
        settings: strict,
        progress: false,
    })
    .unwrap();
    assert!(
        m.warnings.iter().any(|w| w.message.contains("median gap to the nearest depth image is 3.0 ms")),
        "{:?}",
        m.warnings
    );
}

#[test]
fn a_depth_unit_of_zero_is_an_error_naming_file_and_topic() {
    let dir = tempfile::tempdir().unwrap();
    let sim = SimScene::new(&cell(), &SceneSpec::sequence("zero", PathKind::Orbit, 2, 8));
    let (bags, _) = librealsense_bags(dir.path(), &sim, &["--depth-units=0"]);
    let out = dir.path().join("out");
    let e = run(&RunOptions {
        inputs: vec![bags],
        output: out.clone(),
        settings: ShardSettings { pairs: Pairs::Fixed(1), correspondences: 8, ..ShardSettings::default() },
        progress: false,
    })
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("zero.bag")
            && e.contains("/device_0/sensor_0/option/Depth Units/value")
            && e.contains("depth unit 0"),
        "{e}"
    );
    assert!(!out.join("manifest.json").exists(), "nothing is marked complete");
}
