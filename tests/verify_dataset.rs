//! `verify` on a dataset made by `preprocess shard` from the simulated cell:
//! clean as written, and each kind of damage (a flipped byte in a shard, a
//! missing shard, a scene in two roles of a fold, an array of the wrong
//! shape) reported against the right file with a non-zero exit status.

use donkit_dataset_tools::verify::{verify, Report};
use donkit_format::npy::{parse_npy, Array};
use donkit_format::tar::TarReader;
use donkit_preprocess::dataset::{run, RunOptions};
use donkit_preprocess::settings::{Pairs, ShardSettings};
use donkit_sim::cell::{SceneSpec, SimScene};
use donkit_sim::mcap_out::{write_scene, McapOptions};
use donkit_sim::motion::PathKind;
use std::path::Path;

const PAIRS: u32 = 2;
const CORR: usize = 120;

/// Three sequences and a stills scene (all role `fold`), three folds,
/// rendered views, shards of 3 samples.
fn dataset(rec: &Path, out: &Path) {
    let s = donkit_tests::cells::small();
    for (id, path, frames, seed) in
        [("seq-a", PathKind::Orbit, 5, 1), ("seq-b", PathKind::Zoom, 4, 2), ("seq-c", PathKind::Twist, 4, 3)]
    {
        write_scene(
            &SimScene::new(&s, &SceneSpec::sequence(id, path, frames, seed)),
            &rec.join(format!("{id}.mcap")),
            McapOptions::default(),
        )
        .unwrap();
    }
    let mut st = SceneSpec::stills("still-d", 4, 4);
    st.repeat_every = 2;
    write_scene(&SimScene::new(&s, &st), &rec.join("still-d.mcap"), McapOptions::default()).unwrap();
    let mut settings = ShardSettings {
        seed: 5,
        pairs: Pairs::Fixed(PAIRS),
        correspondences: CORR,
        samples_per_shard: 3,
        render_views: true,
        folds: Some(3),
        ..ShardSettings::default()
    };
    // Frames close enough together for some geometric pairs (and their augmented form).
    let t = &mut settings.tables;
    (t.geometric_pairs, t.geometric_correspondences, t.min_baseline_m, t.min_rotation_deg) = (6, 16, 0.0005, 0.05);
    run(&RunOptions { inputs: vec![rec.to_owned()], output: out.to_owned(), settings, progress: false }).unwrap();
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let t = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_dir(&p, &t);
        } else {
            std::fs::copy(&p, &t).unwrap();
        }
    }
}

fn show(r: &Report) -> String {
    r.problems.iter().map(ToString::to_string).collect::<Vec<_>>().join("\n")
}

fn damaged(clean: &Path, name: &str, damage: impl FnOnce(&Path)) -> (tempfile::TempDir, Report) {
    let dir = tempfile::Builder::new().prefix(name).tempdir().unwrap();
    copy_dir(clean, dir.path());
    damage(dir.path());
    let r = verify(dir.path()).unwrap();
    assert_eq!(r.exit_status(), 1, "{name}: damage not detected");
    (dir, r)
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

fn write_json(path: &Path, v: &serde_json::Value) {
    std::fs::write(path, serde_json::to_vec_pretty(v).unwrap()).unwrap();
}

/// Point every manifest entry (and the index) for `rel` at its current bytes,
/// so that only the content checks can object.
fn rehash(root: &Path, rel: &str) {
    let b = std::fs::read(root.join(rel)).unwrap();
    let (size, hash) = (b.len() as u64, blake3::hash(&b).to_hex().to_string());
    let mut m = json(&root.join("manifest.json"));
    let fix = |list: &mut serde_json::Value, path: &str, size: u64, hash: &str| {
        for o in list.as_array_mut().unwrap() {
            if o["path"] == path {
                o["size"] = size.into();
                o["blake3"] = hash.into();
            }
        }
    };
    fix(&mut m["outputs"], rel, size, &hash);
    for s in m["scenes"].as_array_mut().unwrap() {
        fix(&mut s["outputs"], rel, size, &hash);
        for u in s["units"].as_array_mut().into_iter().flatten() {
            fix(&mut u["outputs"], rel, size, &hash);
        }
    }
    if let Some(url) = rel.strip_prefix("shards/") {
        let mut index = json(&root.join("shards/index.json"));
        for e in index["shardlist"].as_array_mut().unwrap() {
            if e["url"] == url {
                e["filesize"] = size.into();
            }
        }
        write_json(&root.join("shards/index.json"), &index);
        let ib = std::fs::read(root.join("shards/index.json")).unwrap();
        let (is, ih) = (ib.len() as u64, blake3::hash(&ib).to_hex().to_string());
        fix(&mut m["outputs"], "shards/index.json", is, &ih);
        for s in m["scenes"].as_array_mut().unwrap() {
            fix(&mut s["outputs"], "shards/index.json", is, &ih);
        }
    }
    write_json(&root.join("manifest.json"), &m);
}

#[test]
fn clean_dataset_verifies_and_each_damage_is_reported_where_it_is() {
    let rec = tempfile::tempdir().unwrap();
    let clean = tempfile::tempdir().unwrap();
    dataset(rec.path(), clean.path());
    let r = verify(clean.path()).unwrap();
    assert!(r.is_clean(), "fresh dataset has problems:\n{}", show(&r));
    assert_eq!(r.exit_status(), 0);
    // 5 + 4 + 4 frames and 4 stills with 2 exact repeats removed → 4.
    assert_eq!(r.checked.samples, 17);
    assert_eq!(r.checked.pairs, 17 * u64::from(PAIRS));
    assert_eq!(r.checked.shards, 2 + 2 + 2 + 2);
    assert_eq!(r.checked.folds, 3);
    assert!(r.checked.correspondences > 17 * u64::from(PAIRS) * CORR as u64 / 2);
    let m = json(&clean.path().join("manifest.json"));
    let tables = m["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|o| Path::new(o["path"].as_str().unwrap()).extension().is_some_and(|e| e == "npz"))
        .count() as u64;
    assert_eq!(r.checked.tables, tables, "every table in the manifest is checked");

    // 1. A flipped byte in the middle of a shard.
    let shard = "shards/seq-a-000000.tar";
    let (_d, r) = damaged(clean.path(), "flip", |root| {
        let p = root.join(shard);
        let mut b = std::fs::read(&p).unwrap();
        let i = b.len() / 2;
        b[i] ^= 0x10;
        std::fs::write(&p, b).unwrap();
    });
    let ps = r.problems_of(shard);
    assert!(ps.iter().any(|p| p.what.contains("blake3")), "{}", show(&r));
    assert!(r.problems.iter().all(|p| p.file == shard), "only the shard is wrong:\n{}", show(&r));

    // 2. A missing shard.
    let gone = "shards/seq-b-000001.tar";
    let (_d, r) = damaged(clean.path(), "missing", |root| std::fs::remove_file(root.join(gone)).unwrap());
    assert!(r.problems_of(gone).iter().any(|p| p.what.contains("missing")), "{}", show(&r));

    // 3. A fold with a scene in two roles: fold 0's test scene also trains.
    let (_d, r) = damaged(clean.path(), "folds", |root| {
        let mut f = json(&root.join("folds.json"));
        let test = f["folds"][0]["test"][0].clone();
        f["folds"][0]["train"].as_array_mut().unwrap().push(test);
        write_json(&root.join("folds.json"), &f);
    });
    let ps = r.problems_of("folds.json");
    assert!(
        ps.iter().any(|p| p.item == "fold 0" && p.what.contains("two roles")),
        "folds problem not reported:\n{}",
        show(&r)
    );
    assert!(ps.iter().any(|p| p.what.contains("blake3")), "the edit also breaks the hash:\n{}", show(&r));

    // 4. An array of the wrong shape (corr.npy with 5 columns), with the
    //    manifest and index updated so that only the array check can see it.
    let member = "seq-a-000001.corr.npy";
    let (_d, r) = damaged(clean.path(), "shape", |root| {
        let p = root.join(shard);
        let members: Vec<_> = TarReader::new(std::fs::File::open(&p).unwrap()).map(Result::unwrap).collect();
        let mut t = Vec::new();
        for m in members {
            let data = if m.name == member {
                let a = parse_npy(&m.data).unwrap();
                let v: Vec<f32> = a.to_f64().chunks(6).flat_map(|r| r[..5].to_vec()).map(|x| x as f32).collect();
                Array::f32(&[a.shape[0], a.shape[1], 5], &v).to_npy()
            } else {
                m.data
            };
            donkit_format::tar::append(&mut t, &m.name, &data).unwrap();
        }
        donkit_format::tar::finish(&mut t).unwrap();
        std::fs::write(&p, t).unwrap();
        rehash(root, shard);
    });
    assert_eq!(r.problems.len(), 1, "{}", show(&r));
    let p = &r.problems[0];
    assert_eq!((p.file.as_str(), p.item.as_str()), (shard, member));
    assert!(p.what.contains(&format!("expected <f4 [{PAIRS}, {CORR}, 6]")), "{p}");
    let j = serde_json::to_value(&r).unwrap();
    assert_eq!(j["problems"][0]["file"], shard, "the JSON report names the file");

    // 5. A leftover temporary file and an unlisted shard.
    let (_d, r) = damaged(clean.path(), "extra", |root| {
        std::fs::write(root.join("shards/seq-c-000009.tar.tmp"), b"x").unwrap();
        std::fs::copy(root.join(shard), root.join("shards/seq-z-000000.tar")).unwrap();
    });
    assert!(r.problems_of("shards/seq-c-000009.tar.tmp")[0].what.contains("temporary"), "{}", show(&r));
    assert!(r.problems_of("shards/seq-z-000000.tar")[0].what.contains("not listed"), "{}", show(&r));

    // 6. An augmented geometric correspondence moved by half a pixel, the
    //    manifest rehashed: only the check against its geometric row sees it.
    let (scene, table) = ["seq-a", "seq-b", "seq-c"]
        .into_iter()
        .map(|s| {
            let rel = format!("geometric_aug/{s}.npz");
            let b = std::fs::read(clean.path().join(&rel)).unwrap();
            (rel, donkit_format::tables::AugmentedGeometricTable::from_npz(&b).unwrap())
        })
        .find(|(_, t)| t.count.iter().any(|&c| c > 0))
        .expect("some scene has augmented geometric rows");
    let (_d, r) = damaged(clean.path(), "geoaug", |root| {
        let mut t = table.clone();
        let m = t.count.iter().position(|&c| c > 0).unwrap();
        t.corr[m * t.correspondences * 4] += 0.5;
        std::fs::write(root.join(&scene), t.to_npz()).unwrap();
        rehash(root, &scene);
    });
    assert_eq!(r.problems.len(), 1, "{}", show(&r));
    assert_eq!(r.problems[0].file, scene);
    assert!(r.problems[0].what.contains("not its geometric row carried through the views"), "{}", show(&r));
}
