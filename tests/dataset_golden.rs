//! Golden bytes of a whole dataset: every file `preprocess shard` writes for
//! two small simulated datasets (tables and folds; rendered views), by size
//! and blake3, against `tests/fixtures/dataset_golden.txt`.
//!
//! The fixture was made by the `preprocess` binary of commit 44fd7f0, before
//! the format moved into `donkit-format`: this test is the proof that the
//! move changed no byte, and it stays as the tripwire for any later change
//! of bytes (which must bump the format version, docs/DATASET_FORMAT.md).
//!
//! On 2026-12-17 the two manifests were re-blessed, and only they: their
//! scene fingerprints now carry the producer's revision (`PRODUCER_REVISION`,
//! docs/DATASET_FORMAT.md), bumped for the tables' back-facing test, which
//! changes no byte of these small datasets' tables.
//!
//! Format 3 (2026-12-17, the augmented geometric pairs) re-blessed the two
//! manifests (format version, `tables.augment` settings, counts) and
//! `folds.json` (`geometric_aug` per role), and added the four
//! `geometric_aug/<scene>.npz`; every other byte is unchanged. Their
//! geometric tables are empty at this size: the augmented rows' bytes are
//! pinned by `views/src/geoaug.rs`'s golden test. Then producer
//! revision 2 (matches placed with the local plane's depth) re-blessed the
//! manifests and the one non-empty match table, `matches/inv-twist.npz`, of
//! each dataset. Producer revision 3 (registered depth's footprints over
//! a farther mesh; these datasets have no unregistered depth) re-blessed
//! the two manifests' fingerprints only. The geometry check inside
//! `shard` (issue 34) re-blessed the two manifests again: their sequence
//! scenes gained `geometry_check` records; no other byte changed. Producer
//! revision 4 (registered depth's edges halfway between the depth pixels
//! either side) re-blessed the two manifests' fingerprints only.
//!
//! To remake the fixture after an intended change: `DONKIT_BLESS=1 cargo
//! test -p donkit-tests --test dataset_golden`, and say why in the commit.
//! `DONKIT_GOLDEN_KEEP=DIR` keeps the recordings and settings, so another
//! build of `preprocess` can be run on the same inputs.

use donkit_preprocess::dataset::{run, RunOptions};
use donkit_preprocess::settings::ShardSettings;
use donkit_schemas::calib::Intrinsics;
use donkit_schemas::meta::{InvarianceAxis, SceneRole};
use donkit_sim::cell::{CellSettings, SceneSpec, SimScene};
use donkit_sim::mcap_out::{write_scene, McapOptions};
use donkit_sim::motion::PathKind;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

/// Tables, folds, stills and an invariance recording.
const TABLES: &str = r#"{"seed": 5, "pairs": {"fixed": 2}, "correspondences": 64, "samples_per_shard": 3,
  "folds": 3, "tables": {"geometric_pairs": 20, "geometric_correspondences": 32, "match_pairs": 12,
  "match_keypoints": 16, "fixed_base_keypoints": 16}}"#;
/// Rendered views at another size, view 1 the original.
const VIEWS: &str = r#"{"seed": 6, "pairs": {"fixed": 2}, "correspondences": 32, "samples_per_shard": 4,
  "render_views": true, "aug": {"size": [60, 80], "both_views": false}, "tables": {"geometric_pairs": 0}}"#;

fn recordings(dir: &Path) {
    let mut s = CellSettings::default();
    s.wrist.intrinsics = Intrinsics::new(160, 120, 150.0, 151.0, 81.3, 58.9);
    s.bin.intrinsics = Intrinsics::new(162, 100, 148.0, 148.0, 80.6, 50.1);
    let mut specs = vec![
        SceneSpec::sequence("seq-a", PathKind::Orbit, 6, 1),
        SceneSpec::sequence("seq-b", PathKind::Zoom, 6, 2),
        SceneSpec::sequence("seq-c", PathKind::Orbit, 5, 3),
        SceneSpec::stills("still-d", 4, 4),
    ];
    let mut inv = SceneSpec::sequence("inv-twist", PathKind::Twist, 5, 5);
    inv.role = SceneRole::Invariance(InvarianceAxis::Twist);
    specs.push(inv);
    for spec in &specs {
        let path = dir.join(format!("{}.mcap", spec.id));
        write_scene(&SimScene::new(&s, spec), &path, McapOptions::default()).unwrap();
    }
}

/// `name path size blake3` of every file under `root`, sorted.
fn listing(name: &str, root: &Path) -> String {
    let mut out = String::new();
    for (rel, bytes) in donkit_tests::all_bytes(root) {
        let h = blake3::hash(&bytes).to_hex();
        writeln!(out, "{name} {} {} {h}", rel.display(), bytes.len()).unwrap();
    }
    out
}

#[test]
fn every_dataset_byte_is_what_the_format_writes() {
    let dir = tempfile::tempdir().unwrap();
    let keep = std::env::var_os("DONKIT_GOLDEN_KEEP").map(std::path::PathBuf::from);
    let inputs = keep.clone().unwrap_or_else(|| dir.path().join("rec"));
    std::fs::create_dir_all(&inputs).unwrap();
    recordings(&inputs);
    let mut got = String::new();
    for (name, json) in [("tables", TABLES), ("views", VIEWS)] {
        let settings: ShardSettings = serde_json::from_str(json).unwrap();
        if let Some(k) = &keep {
            std::fs::write(k.join(format!("{name}.settings.json")), json).unwrap();
        }
        let out = dir.path().join(name);
        run(&RunOptions { inputs: vec![inputs.clone()], output: out.clone(), settings, progress: false }).unwrap();
        got.push_str(&listing(name, &out));
    }
    let fixture = donkit_tests::workspace_root().join("tests/fixtures/dataset_golden.txt");
    if std::env::var_os("DONKIT_BLESS").is_some() {
        std::fs::write(&fixture, &got).unwrap();
        return;
    }
    let want = std::fs::read_to_string(&fixture).unwrap();
    let lines = |s: &str| -> BTreeMap<String, String> {
        s.lines()
            .map(|l| {
                let (name, rest) = l.split_once(' ').unwrap();
                let (path, rest) = rest.split_once(' ').unwrap();
                (format!("{name} {path}"), rest.to_owned())
            })
            .collect()
    };
    let (want, got) = (lines(&want), lines(&got));
    let differ: Vec<String> = want
        .keys()
        .chain(got.keys())
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .filter(|k| want.get(*k) != got.get(*k))
        .map(|k| format!("{k}: want {:?}, got {:?}", want.get(k), got.get(k)))
        .collect();
    assert!(differ.is_empty(), "{} file(s) differ from the golden dataset:\n{}", differ.len(), differ.join("\n"));
    assert!(want.len() > 40, "the fixture lists {} files", want.len());
}
