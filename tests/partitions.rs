//! `preprocess shard --partition I/N` + `merge` gives the same bytes as one
//! run; a merge with a partition missing or from other settings is a clear
//! error; a stills-only dataset is split into folds by bin configuration
//! and no shard mixes folds.

use donkit_preprocess::dataset::{merge, run, run_partition, Partition, RunOptions};
use donkit_preprocess::settings::{Pairs, ShardSettings};
use donkit_schemas::meta::SceneRole;
use donkit_sim::cell::{SceneSpec, SimScene};
use donkit_sim::mcap_out::{write_scene, McapOptions};
use donkit_sim::motion::PathKind;
use donkit_tests::all_bytes;
use std::collections::BTreeMap;
use std::path::Path;

fn settings() -> ShardSettings {
    let mut s = ShardSettings {
        seed: 5,
        pairs: Pairs::Fixed(2),
        correspondences: 100,
        samples_per_shard: 3,
        folds: Some(3),
        ..ShardSettings::default()
    };
    s.tables.match_pairs = 20;
    s.tables.match_keypoints = 50;
    s.tables.geometric_pairs = 10;
    s.tables.geometric_correspondences = 100;
    s
}

fn opts(rec: &Path, out: &Path, s: ShardSettings) -> RunOptions {
    RunOptions { inputs: vec![rec.to_owned()], output: out.to_owned(), settings: s, progress: false }
}

#[test]
fn three_partitions_and_a_merge_equal_one_run() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    let c = donkit_tests::cells::moving(donkit_tests::cells::small());
    for (i, id) in ["s-a", "s-b", "s-c"].iter().enumerate() {
        let sim = SimScene::new(&c, &SceneSpec::sequence(id, PathKind::Orbit, 7, i as u64));
        write_scene(&sim, &rec.join(format!("{id}.mcap")), McapOptions::default()).unwrap();
    }
    let mut st = SceneSpec::stills("bin", 4, 9);
    st.role = SceneRole::Holdout;
    write_scene(&SimScene::new(&c, &st), &rec.join("bin.mcap"), McapOptions::default()).unwrap();

    let one = dir.path().join("one");
    run(&opts(&rec, &one, settings())).unwrap();
    let parts = dir.path().join("parts");
    // Merging before every partition has finished says which one is missing.
    run_partition(&opts(&rec, &parts, settings()), Partition { index: 0, count: 3 }).unwrap();
    let e = merge(&parts).unwrap_err().to_string();
    assert!(e.contains("partition 1 of 3 has not finished"), "{e}");
    // A partition run with other settings is refused.
    let other = ShardSettings { seed: 6, ..settings() };
    run_partition(&opts(&rec, &parts, other), Partition { index: 1, count: 3 }).unwrap();
    let e = merge(&parts).unwrap_err().to_string();
    assert!(e.contains("its plan differs"), "{e}");
    // Partitions in any order, then the merge.
    for i in [2, 1] {
        let r = run_partition(&opts(&rec, &parts, settings()), Partition { index: i, count: 3 }).unwrap();
        assert!(r.units_owned > 0 && r.units_owned < r.units_total);
    }
    let m = merge(&parts).unwrap();
    assert!(!parts.join("partitions").exists(), "the merge consumes the partition files");
    let (a, b) = (all_bytes(&one), all_bytes(&parts));
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    for (k, v) in &a {
        assert!(v == &b[k], "{} differs between one run and 3 partitions + merge", k.display());
    }
    assert!(m.outputs.iter().any(|o| o.path == "matches/s-a.npz"));
    assert!(a.contains_key(Path::new("folds.json")));
}

#[test]
fn a_stills_only_dataset_is_split_by_bin_configuration() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    let c = donkit_tests::cells::moving(donkit_tests::cells::small());
    let st = SceneSpec::stills("bin", 7, 4);
    assert_eq!(st.role, SceneRole::Fold);
    write_scene(&SimScene::new(&c, &st), &rec.join("bin.mcap"), McapOptions::default()).unwrap();
    let out = dir.path().join("out");
    let m = run(&opts(&rec, &out, settings())).unwrap();
    let folds: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("folds.json")).unwrap()).unwrap();
    assert_eq!(folds["split"], "configs");
    let groups = folds["groups"].as_array().unwrap();
    assert_eq!(groups.len(), 3);
    // 7 configurations → groups of 3, 2, 2, each frame in the group of its configuration.
    let sizes: Vec<usize> = groups.iter().map(|g| g["configs"].as_array().unwrap().len()).collect();
    assert_eq!(sizes, [3, 2, 2]);
    let frames: Vec<usize> = groups.iter().map(|g| g["frames"].as_array().unwrap().len()).collect();
    assert_eq!(frames.iter().sum::<usize>() as u64, m.counts["frames"]);
    // No shard mixes folds: each shard belongs to exactly one group.
    let mut owner: BTreeMap<String, String> = BTreeMap::new();
    for f in folds["folds"].as_array().unwrap() {
        for role in ["train", "val", "test"] {
            let names = f[role].as_array().unwrap();
            let shards = f["shards"][role].as_array().unwrap();
            if role == "test" {
                assert_eq!(names.len(), 1);
                for s in shards {
                    let prev = owner.insert(s.as_str().unwrap().to_owned(), names[0].as_str().unwrap().to_owned());
                    assert!(prev.is_none(), "{s} tested in two folds");
                }
            }
        }
        // Disjoint roles.
        let t: Vec<&serde_json::Value> = f["shards"]["test"].as_array().unwrap().iter().collect();
        assert!(t.iter().all(|s| !f["shards"]["train"].as_array().unwrap().contains(s)));
        assert!(t.iter().all(|s| !f["shards"]["val"].as_array().unwrap().contains(s)));
    }
    assert_eq!(owner.len() as u64, m.counts["shards"], "every shard is tested exactly once");
    // Fewer stills than folds is an error that says so, and leaves the previous dataset as it was.
    let before = std::fs::read(out.join("manifest.json")).unwrap();
    let st = SceneSpec::stills("bin", 2, 4);
    write_scene(&SimScene::new(&c, &st), &rec.join("bin.mcap"), McapOptions::default()).unwrap();
    let e = run(&opts(&rec, &out, settings())).unwrap_err().to_string();
    assert!(e.contains("the stills scene `bin` has only 2 frame(s); need at least 3"), "{e}");
    assert_eq!(std::fs::read(out.join("manifest.json")).unwrap(), before);
}
