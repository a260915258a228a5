//! `inspect` on a dataset made from the simulated cell: the MCAP read back
//! with the independent Python readers, its annotation points equal to
//! `corr.npy` (+ 0.5: Foxglove's pixel-corner origin), its views equal to
//! the views `preprocess --render-views` writes for the same seed, and the
//! contact sheet of the documented size with the dots where they belong.

use donkit_dataset_tools::inspect::{draw, inspect, point_color, InspectOptions, SHEET_GAP};
use donkit_format::npy::parse_npy;
use donkit_format::tar::TarReader;
use donkit_preprocess::dataset::{run, RunOptions};
use donkit_preprocess::settings::{Pairs, ShardSettings};
use donkit_schemas::calib::Intrinsics;
use donkit_schemas::msg::{self, CompressedImage, MessageKind};
use donkit_sim::cell::{CellSettings, SceneSpec, SimScene};
use donkit_sim::mcap_out::{write_scene, McapOptions};
use donkit_sim::motion::PathKind;
use donkit_tests::{read_mcap, run_python};
use std::collections::BTreeMap;
use std::path::Path;

const POINTS: usize = 60;
const LINES: usize = 10;

fn make(rec: &Path, out: &Path, render_views: bool) {
    let settings = ShardSettings {
        seed: 21,
        pairs: Pairs::Fixed(3),
        correspondences: 150,
        samples_per_shard: 4,
        render_views,
        ..ShardSettings::default()
    };
    run(&RunOptions { inputs: vec![rec.to_owned()], output: out.to_owned(), settings, progress: false }).unwrap();
}

/// Every member of a sample, read with a plain loop over the tar.
fn sample(root: &Path, shard: &str, key: &str) -> BTreeMap<String, Vec<u8>> {
    TarReader::new(std::fs::File::open(root.join(shard)).unwrap())
        .map(Result::unwrap)
        .filter_map(|m| m.name.strip_prefix(&format!("{key}.")).map(|s| (s.to_owned(), m.data.clone())))
        .collect()
}

/// Equal up to the JSON round trip (serde_json parses the last digit approximately).
fn close(a: [f64; 2], b: [f64; 2]) -> bool {
    (a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9
}

fn rgb(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
    let im = image::load_from_memory(bytes).unwrap().to_rgb8();
    (im.width(), im.height(), im.into_raw())
}

#[test]
fn mcap_annotations_are_the_stored_correspondences_and_the_sheet_has_its_size() {
    let rec = tempfile::tempdir().unwrap();
    let mut cell = CellSettings::default();
    cell.wrist.intrinsics = Intrinsics::new(160, 120, 150.0, 151.0, 81.3, 58.9);
    write_scene(
        &SimScene::new(&cell, &SceneSpec::sequence("seq-a", PathKind::Orbit, 12, 1)),
        &rec.path().join("seq-a.mcap"),
        McapOptions::default(),
    )
    .unwrap();
    // Without stored views (inspect renders them) and with (the reference).
    let (plain, views) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    make(rec.path(), plain.path(), false);
    make(rec.path(), views.path(), true);
    let out = tempfile::tempdir().unwrap();
    let (mcap_path, sheet_path) = (out.path().join("inspect.mcap"), out.path().join("sheet.png"));
    let opts = InspectOptions {
        dataset: plain.path().to_owned(),
        scene: Some("seq-a".into()),
        frames: vec![4, 1],
        pairs: vec![0, 2],
        points: POINTS,
        lines: LINES,
        table_rows: 0,
        mcap: Some(mcap_path.clone()),
        sheet: Some(sheet_path.clone()),
        tile_height: 90,
        ..InspectOptions::default()
    };
    let summary = inspect(&opts).unwrap();
    let steps: Vec<(String, usize)> = summary.steps.iter().map(|s| (s.keys[0].clone(), s.index)).collect();
    let want: Vec<(String, usize)> =
        [("seq-a-000001", 0), ("seq-a-000001", 2), ("seq-a-000004", 0), ("seq-a-000004", 2)]
            .iter()
            .map(|(k, p)| ((*k).to_owned(), *p))
            .collect();
    assert_eq!(steps, want, "frames in order, the chosen pairs of each");
    assert!(summary.steps.iter().all(|s| !s.stored_views && s.points == POINTS && s.lines == LINES));

    let report = run_python("check_inspect.py", &[&mcap_path]);
    assert_eq!(report["metadata"]["inspect"]["scene"], "seq-a");
    assert_eq!(report["messages"].as_u64().unwrap(), summary.mcap_messages);
    for topic in ["/wrist_camera/color/image", "/inspect/view1/annotations", "/inspect/pair/annotations"] {
        assert_eq!(report["topics"][topic]["count"], 4, "{topic}");
    }
    assert_eq!(report["topics"]["/inspect/pair/annotations"]["schema"], "foxglove.ImageAnnotations");
    let ann = |topic: &str, t: u64| {
        report["annotations"]
            .as_array()
            .unwrap()
            .iter()
            .find(|a| a["topic"] == topic && a["log_time"] == t)
            .unwrap_or_else(|| panic!("no {topic} at {t}"))
            .clone()
    };
    let img = |topic: &str, t: u64| {
        report["images"].as_array().unwrap().iter().find(|a| a["topic"] == topic && a["log_time"] == t).unwrap().clone()
    };
    let pts = |v: &serde_json::Value| -> Vec<[f64; 2]> {
        v["points"].as_array().unwrap().iter().map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()]).collect()
    };
    let (msgs, _) = read_mcap(&mcap_path);
    for step in &summary.steps {
        let (key, p, t) = (&step.keys[0], step.index, step.time_ns);
        let frame: usize = key.rsplit('-').next().unwrap().parse().unwrap();
        let shard = format!("shards/seq-a-{:06}.tar", frame / 4);
        let s = sample(plain.path(), &shard, key);
        let corr = parse_npy(&s["corr.npy"]).unwrap();
        let n = corr.shape[1];
        let c = corr.to_f64();
        let aug: serde_json::Value = serde_json::from_slice(&s["aug.json"]).unwrap();
        assert!(aug[p]["count"].as_u64().unwrap() as usize >= POINTS);
        let row = |r: usize, col: usize| [c[(p * n + r) * 6 + col] + 0.5, c[(p * n + r) * 6 + col + 1] + 0.5];
        // Original, view 1 and view 2: the first POINTS rows of pair p, +0.5.
        for (topic, col) in [
            ("/wrist_camera/color/annotations", 4),
            ("/inspect/view1/annotations", 0),
            ("/inspect/view2/annotations", 2),
        ] {
            let a = ann(topic, t);
            assert_eq!(a["metadata"]["keys"], key.as_str());
            assert_eq!(a["metadata"]["index"], p.to_string());
            let got = pts(&a["points"][0]);
            assert_eq!(a["points"][0]["type"], "POINTS");
            assert_eq!(got.len(), POINTS);
            for (r, g) in got.iter().enumerate() {
                assert!(close(*g, row(r, col)), "{topic} {key} pair {p} row {r}: {g:?} vs {:?}", row(r, col));
            }
            assert_eq!(a["points"][0]["colors"], POINTS);
        }
        // The side-by-side pair: view-2 points shifted by view 1's width, lines linking the first rows.
        let w1 = f64::from(aug[p]["view1"]["crop"]["size"][1].as_u64().unwrap() as u32);
        let a = ann("/inspect/pair/annotations", t);
        let right = pts(&a["points"][1]);
        assert!(close(right[7], [row(7, 2)[0] + w1, row(7, 2)[1]]));
        assert_eq!(a["points"][2]["type"], "LINE_LIST");
        let lines = pts(&a["points"][2]);
        assert_eq!(lines.len(), 2 * LINES);
        assert!(close(lines[6], row(3, 0)) && close(lines[7], [row(3, 2)[0] + w1, row(3, 2)[1]]));
        // Images: the original is the shard's bytes; the views have aug.json's sizes.
        assert_eq!(
            (
                img("/wrist_camera/color/image", t)["width"].as_u64(),
                img("/wrist_camera/color/image", t)["height"].as_u64()
            ),
            (Some(160), Some(120))
        );
        for (topic, v) in [("/inspect/view1/image", "view1"), ("/inspect/view2/image", "view2")] {
            let size = &aug[p][v]["crop"]["size"];
            let i = img(topic, t);
            assert_eq!((i["height"].clone(), i["width"].clone()), (size[0].clone(), size[1].clone()), "{topic}");
        }
        let orig = msgs.iter().find(|m| m.topic == "/wrist_camera/color/image" && m.log_time == t).unwrap();
        let orig: CompressedImage = msg::decode(MessageKind::CompressedImage, &orig.data).unwrap();
        assert_eq!(orig.data.as_ref(), s["rgb.png"].as_slice(), "the original is passed through");
        // The rendered views are the views preprocess --render-views stores.
        let stored = sample(views.path(), &shard, key);
        for (topic, tag) in [("/inspect/view1/image", "a"), ("/inspect/view2/image", "b")] {
            let m = msgs.iter().find(|m| m.topic == topic && m.log_time == t).unwrap();
            let shown: CompressedImage = msg::decode(MessageKind::CompressedImage, &m.data).unwrap();
            assert!(rgb(&shown.data) == rgb(&stored[&format!("v{p}{tag}.png")]), "{topic} {key} pair {p}");
        }
    }

    // Tables: the first row of each, its first valid keypoints in A and B.
    let tables =
        InspectOptions { table_rows: 1, mcap: Some(out.path().join("tables.mcap")), sheet: None, ..opts.clone() };
    let summary_t = inspect(&tables).unwrap();
    let report_t = run_python("check_inspect.py", &[&out.path().join("tables.mcap")]);
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(plain.path().join("manifest.json")).unwrap()).unwrap();
    let listed = |rel: &str| manifest["outputs"].as_array().unwrap().iter().any(|o| o["path"] == rel);
    let mut shown_tables = 0;
    for dir in ["geometric", "matches"] {
        let rel = format!("{dir}/seq-a.npz");
        assert!(listed(&rel), "a sequence scene has {rel}");
        let arrays: BTreeMap<String, donkit_format::npy::Array> =
            donkit_format::npy::parse_npz(&std::fs::read(plain.path().join(&rel)).unwrap())
                .unwrap()
                .into_iter()
                .collect();
        let (ua, ub) = (arrays["uv_a"].to_f64(), arrays["uv_b"].to_f64());
        let (m, k) = (arrays["uv_a"].shape[0], arrays["uv_a"].shape[1]);
        let Some(step) = summary_t.steps.iter().find(|s| s.kind == dir) else {
            assert_eq!(m, 0, "{rel} has rows but no step");
            continue;
        };
        let ok: Vec<bool> = if dir == "geometric" {
            let c = arrays["count"].to_f64()[0] as usize;
            (0..k).map(|j| j < c).collect()
        } else {
            arrays["valid"].data[..k].iter().map(|&b| b != 0).collect()
        };
        let want: Vec<usize> = (0..k).filter(|&j| ok[j]).take(POINTS).collect();
        let fa = arrays["frame_a"].to_f64()[0] as usize;
        assert_eq!(step.keys[0], format!("seq-a-{fa:06}"));
        let a = report_t["annotations"]
            .as_array()
            .unwrap()
            .iter()
            .find(|a| a["topic"] == format!("/inspect/{dir}/a/annotations") && a["log_time"] == step.time_ns)
            .unwrap();
        let b = report_t["annotations"]
            .as_array()
            .unwrap()
            .iter()
            .find(|a| a["topic"] == format!("/inspect/{dir}/b/annotations") && a["log_time"] == step.time_ns)
            .unwrap();
        let (pa, pb) = (pts(&a["points"][0]), pts(&b["points"][0]));
        assert_eq!(pa.len(), want.len());
        for (i, &j) in want.iter().enumerate() {
            assert!(close(pa[i], [ua[j * 2] + 0.5, ua[j * 2 + 1] + 0.5]), "{rel} A keypoint {j}");
            assert!(close(pb[i], [ub[j * 2] + 0.5, ub[j * 2 + 1] + 0.5]), "{rel} B keypoint {j}");
        }
        shown_tables += 1;
    }
    assert_eq!(shown_tables, 2, "both tables have rows to show");

    // The sheet: 4 rows of [original | view 1 | view 2], each 90 px high.
    let (sw, sh, px) = rgb(&std::fs::read(&sheet_path).unwrap());
    assert_eq!(Some((sw, sh)), summary.sheet_size);
    let tw = draw::scaled_width(160, 120, 90);
    assert_eq!(tw, 120);
    assert_eq!((sw, sh), (SHEET_GAP + 3 * (tw + SHEET_GAP), SHEET_GAP + 4 * (90 + SHEET_GAP)));
    // The last dot drawn on the first row's view 2 has its colour at its centre.
    let s = sample(plain.path(), "shards/seq-a-000000.tar", "seq-a-000001");
    let c = parse_npy(&s["corr.npy"]).unwrap().to_f64();
    let last = POINTS - 1;
    let q = draw::tile_point([c[last * 6 + 2], c[last * 6 + 3]], 160, 120, tw, 90, SHEET_GAP + 2 * (tw + SHEET_GAP));
    let (x, y) = (q[0].floor() as usize, q[1].floor() as usize + SHEET_GAP as usize);
    let i = (y * sw as usize + x) * 3;
    assert_eq!([px[i], px[i + 1], px[i + 2]], point_color(last));
}
