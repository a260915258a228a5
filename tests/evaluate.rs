//! The evaluation end to end on the simulated cell: recordings → `preprocess
//! shard` (with folds) → match tables → the method's table for the ground
//! truth, the image-patch baseline and random predictions. The baseline must
//! land far from both ends: ground truth ≪ baseline ≪ random.
//!
//! The match tables are built here from the simulator's exact ground truth
//! (object pixels of A visible in B, exact projection), so the figures do
//! not depend on the producer in `preprocess`; the producer's own tables,
//! when it writes non-empty ones, are evaluated too.

use donkit_eval::baseline::PatchSettings;
use donkit_eval::data::MatchTable;
use donkit_eval::{evaluate, write_patch_descriptors, write_plots, EvalOptions, Evaluation, Selection, Source};
use donkit_preprocess::dataset::{run, RunOptions};
use donkit_preprocess::settings::{Pairs, ShardSettings};
use donkit_schemas::calib::Intrinsics;
use donkit_sim::cell::{SceneSpec, SimScene};
use donkit_sim::mcap_out::{write_scene, McapOptions};
use donkit_sim::motion::PathKind;
use donkit_sim::scene::ID_FIRST_OBJECT;
use std::collections::BTreeMap;
use std::path::Path;

const SCENES: [(&str, PathKind, u64); 3] =
    [("ev-a", PathKind::Orbit, 1), ("ev-b", PathKind::Zoom, 2), ("ev-c", PathKind::Twist, 3)];
const FRAMES: u32 = 10;
const PAIRS: usize = 16;
const KEYPOINTS: usize = 60;

fn sims() -> Vec<SimScene> {
    let s = donkit_tests::cells::moving(donkit_tests::cells::small_wrist());
    SCENES.iter().map(|&(id, path, seed)| SimScene::new(&s, &SceneSpec::sequence(id, path, FRAMES, seed))).collect()
}

fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The exact match table of `sim`: PAIRS pairs, KEYPOINTS object pixels of
/// A visible in B each; frame indices from `frames/<scene>.json` by stamp.
fn truth_table(sim: &SimScene, dataset: &Path) -> MatchTable {
    let id = sim.spec.id.as_str();
    let doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dataset.join(format!("frames/{id}.json"))).unwrap()).unwrap();
    let index_of: BTreeMap<u64, i32> = doc["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| (r["stamp_ns"].as_u64().unwrap(), r["frame_index"].as_i64().unwrap() as i32))
        .collect();
    let truths: Vec<_> = (0..FRAMES).map(|i| sim.truth(i)).collect();
    let n = FRAMES as usize;
    let mut t = MatchTable {
        frame_a: vec![],
        frame_b: vec![],
        keypoints: KEYPOINTS,
        uv_a: vec![],
        uv_b: vec![],
        z_a: vec![],
        z_b: vec![],
        valid: vec![],
        motion: vec![],
    };
    for m in 0..PAIRS {
        let a = m % n;
        let b = (a + 1 + (m / n) % 2) % n; // neighbours one or two frames apart
        let (ta, tb) = (&truths[a], &truths[b]);
        let (w, h) = (ta.frame.width as usize, ta.frame.height as usize);
        let b_from_world = tb.world_from_camera.inverse();
        let mut cand = Vec::new();
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                if ta.frame.object_id[i] < ID_FIRST_OBJECT {
                    continue;
                }
                let pb = b_from_world.transform_point(ta.frame.world_xyz[i]);
                let Some([ub, vb]) = tb.intrinsics.project(pb) else { continue };
                if !((0.0..=(w - 1) as f64).contains(&ub) && (0.0..=(h - 1) as f64).contains(&vb)) {
                    continue;
                }
                let j = vb.round() as usize * w + ub.round() as usize;
                if (tb.frame.depth_m[j] - pb[2]).abs() < 0.01 {
                    cand.push((u, v, ub, vb, ta.frame.depth_m[i], pb[2]));
                }
            }
        }
        assert!(cand.len() >= KEYPOINTS, "{id} pair {a}->{b}: only {} visible object pixels", cand.len());
        // Partial Fisher–Yates: KEYPOINTS distinct candidates.
        for k in 0..KEYPOINTS {
            let r = k + (mix((m as u64) << 32 | k as u64) % (cand.len() - k) as u64) as usize;
            cand.swap(k, r);
        }
        let mut ratios = Vec::new();
        for &(u, v, ub, vb, za, zb) in &cand[..KEYPOINTS] {
            t.uv_a.extend([u as f32, v as f32]);
            t.uv_b.extend([ub as f32, vb as f32]);
            t.z_a.push(za as f32);
            t.z_b.push(zb as f32);
            t.valid.push(true);
            ratios.push(za / zb);
        }
        ratios.sort_by(f64::total_cmp);
        let (qa, qb) = (ta.world_from_camera.rotation, tb.world_from_camera.rotation);
        let q = qa.conjugate() * qb;
        let mut twist = 2.0 * q.z.atan2(q.w).to_degrees();
        while twist > 180.0 {
            twist -= 360.0;
        }
        while twist <= -180.0 {
            twist += 360.0;
        }
        let (za, zb) = (qa.rotate([0.0, 0.0, 1.0]), qb.rotate([0.0, 0.0, 1.0]));
        let tilt = (za[0] * zb[0] + za[1] * zb[1] + za[2] * zb[2]).clamp(-1.0, 1.0).acos().to_degrees();
        let zoom = f64::midpoint(ratios[(KEYPOINTS - 1) / 2], ratios[KEYPOINTS / 2]);
        t.motion.push([twist, tilt, zoom]);
        t.frame_a.push(index_of[&ta.stamp_ns]);
        t.frame_b.push(index_of[&tb.stamp_ns]);
    }
    t
}

/// Recordings and `preprocess shard --folds 3` into `out`.
fn dataset(rec: &Path, out: &Path) {
    for sim in sims() {
        write_scene(&sim, &rec.join(format!("{}.mcap", sim.spec.id.as_str())), McapOptions::default()).unwrap();
    }
    run(&RunOptions { inputs: vec![rec.to_owned()], output: out.to_owned(), settings: settings(), progress: false })
        .unwrap();
}

/// The preprocessing settings of these tests: 3 folds, PAIRS × KEYPOINTS tables, no geometric pairs.
fn settings() -> ShardSettings {
    let mut settings = ShardSettings {
        seed: 5,
        pairs: Pairs::Fixed(1),
        correspondences: 50,
        samples_per_shard: 4,
        folds: Some(3),
        ..ShardSettings::default()
    };
    settings.tables.geometric_pairs = 0;
    settings.tables.match_pairs = PAIRS;
    settings.tables.match_keypoints = KEYPOINTS;
    settings.tables.fixed_base_keypoints = KEYPOINTS;
    settings
}

fn eval_with(out: &Path, source: Source, threads: usize) -> Evaluation {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| evaluate(&EvalOptions::new(out, source))).unwrap()
}

/// The three ends of the scale on the tables currently in `out/matches`.
fn ladder(out: &Path, what: &str) -> (Evaluation, Evaluation, Evaluation) {
    let truth = eval_with(out, Source::Truth, 2);
    let patch = eval_with(out, Source::Patch(PatchSettings::default()), 2);
    let random = eval_with(out, Source::Random { seed: 1 }, 2);
    println!("== {what}: ground truth\n{}", truth.report.table());
    println!("== {what}: image-patch baseline\n{}", patch.report.table());
    println!("== {what}: random\n{}", random.report.table());
    let (t, p, r) = (&truth.report.overall, &patch.report.overall, &random.report.overall);
    assert_eq!((t.mean_px, t.q95_px, t.auc), (Some(0.0), Some(0.0), Some(1.0)), "{what}: truth scores perfectly");
    assert_eq!(p.count, r.count);
    // Far worse than the ground truth …
    assert!(p.mean_px.unwrap() > 2.0 && p.q90_px.unwrap() > 5.0 && p.auc.unwrap() < 0.95, "{what}: {p:?}");
    // … and far better than random.
    assert!(r.median_px.unwrap() > 30.0, "{what}: random {r:?}");
    assert!(p.median_px.unwrap() * 5.0 < r.median_px.unwrap(), "{what}: patch {p:?} vs random {r:?}");
    assert!(p.pck_at(10).unwrap() > 3.0 * r.pck_at(10).unwrap(), "{what}: patch {p:?} vs random {r:?}");
    assert!(p.auc.unwrap() > r.auc.unwrap() + 0.25, "{what}: patch {p:?} vs random {r:?}");
    (truth, patch, random)
}

#[test]
fn patch_baseline_lies_between_ground_truth_and_random() {
    let rec = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    dataset(rec.path(), out.path());
    // The producer's tables, kept for the second round.
    let produced: Vec<(String, Option<Vec<u8>>)> = SCENES
        .iter()
        .map(|(id, _, _)| (id.to_string(), std::fs::read(out.path().join(format!("matches/{id}.npz"))).ok()))
        .collect();
    for sim in sims() {
        let t = truth_table(&sim, out.path());
        std::fs::write(out.path().join(format!("matches/{}.npz", sim.spec.id.as_str())), t.to_npz()).unwrap();
    }
    let (_, patch, _) = ladder(out.path(), "exact tables");
    // Every fold's test scene was evaluated, one scene per fold.
    assert_eq!(patch.report.folds.len(), 3);
    assert!(patch.report.folds.iter().all(|f| f.scenes.len() == 1 && f.pairs == PAIRS));
    assert_eq!(patch.report.overall.count, 3 * PAIRS * KEYPOINTS);
    // Motion bins hold every pair exactly once (or count it as outside).
    for m in &patch.report.motion {
        assert_eq!(m.bins.iter().map(|b| b.pairs).sum::<usize>() + m.outside_pairs, 3 * PAIRS, "{:?}", m.motion);
    }
    // Same bytes on one thread.
    let one = eval_with(out.path(), Source::Patch(PatchSettings::default()), 1);
    assert_eq!(serde_json::to_string(&one.report).unwrap(), serde_json::to_string(&patch.report).unwrap());
    // The descriptor-image path (files on disk) gives the in-memory baseline's errors.
    let desc = tempfile::tempdir().unwrap();
    let n = write_patch_descriptors(out.path(), "ev-a", &PatchSettings::default(), desc.path()).unwrap();
    assert_eq!(n, FRAMES as usize);
    let scene = |source| {
        let mut o = EvalOptions::new(out.path(), source);
        o.selection = Selection::Scenes(vec!["ev-a".into()]);
        evaluate(&o).unwrap()
    };
    let from_files = scene(Source::Descriptors(desc.path().to_owned()));
    let in_memory = scene(Source::Patch(PatchSettings::default()));
    assert_eq!(from_files.errors_px, in_memory.errors_px);
    let fold_of_a = patch.report.scenes.iter().find(|s| s.scene == "ev-a").unwrap();
    assert_eq!(from_files.report.overall, fold_of_a.summary);
    // Plots: five PNGs that decode.
    let plots = tempfile::tempdir().unwrap();
    let files = write_plots(&patch, plots.path()).unwrap();
    assert_eq!(files.len(), 5);
    for f in &files {
        let img = image::open(f).unwrap();
        assert_eq!((img.width(), img.height()), (720, 480), "{}", f.display());
    }
    // The producer's tables, where it wrote non-empty ones.
    let mut any = false;
    for (id, bytes) in &produced {
        let path = out.path().join(format!("matches/{id}.npz"));
        match bytes {
            Some(b) if MatchTable::from_npz(b).is_ok_and(|t| t.pairs() > 0) => {
                std::fs::write(&path, b).unwrap();
                any = true;
            }
            _ => {
                // Keep the exact table for this scene.
            }
        }
    }
    if any {
        ladder(out.path(), "preprocess tables");
    } else {
        println!("preprocess wrote no non-empty match tables: only the exact tables were evaluated");
    }
}

/// A dataset with a scene of every role: three fold scenes, a novel-object
/// scene, a held-out scene, a twist invariance scene, and a held-out stills
/// scene of the bin camera (no depth, so no table).
fn dataset_of_every_role(rec: &Path, out: &Path) {
    use donkit_schemas::meta::{InvarianceAxis, SceneRole};
    use donkit_sim::scene::ObjectFamily;
    let mut s = donkit_tests::cells::moving(donkit_tests::cells::small_wrist());
    s.bin.intrinsics = Intrinsics::new(96, 64, 88.0, 88.0, 48.0, 32.0);
    let mut specs: Vec<SceneSpec> =
        SCENES.iter().map(|&(id, path, seed)| SceneSpec::sequence(id, path, FRAMES, seed)).collect();
    let mut novel = SceneSpec::sequence("ev-n", PathKind::Orbit, FRAMES, 11);
    novel.role = SceneRole::Novel;
    novel.objects = ObjectFamily::Novel;
    let mut holdout = SceneSpec::sequence("ev-h", PathKind::Orbit, FRAMES, 12);
    holdout.role = SceneRole::Holdout;
    let mut twist = SceneSpec::sequence("ev-t", PathKind::Twist, FRAMES, 13);
    twist.role = SceneRole::Invariance(InvarianceAxis::Twist);
    let mut stills = SceneSpec::stills("ev-s", 3, 14);
    stills.role = SceneRole::Holdout;
    specs.extend([novel, holdout, twist, stills]);
    for (i, spec) in specs.iter_mut().enumerate() {
        spec.offset_ns = i as u64 * 3_600_000_000_000;
        let sim = SimScene::new(&s, spec);
        write_scene(&sim, &rec.join(format!("{}.mcap", spec.id.as_str())), McapOptions::default()).unwrap();
    }
    run(&RunOptions { inputs: vec![rec.to_owned()], output: out.to_owned(), settings: settings(), progress: false })
        .unwrap();
}

#[test]
fn evaluation_sets_select_scenes_by_role_and_compare_sources_side_by_side() {
    use donkit_eval::sets::{compare, present, EvalSet, NamedSource};
    let rec = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    dataset_of_every_role(rec.path(), out.path());
    let sets = present(out.path(), &EvalSet::parse_list("all").unwrap()).unwrap();
    let sources: Vec<NamedSource> = ["truth", "chance=random:3"]
        .iter()
        .map(|s| NamedSource::parse(s, &PatchSettings::default()).unwrap())
        .collect();
    let base = EvalOptions::new(out.path(), Source::Truth);
    let cmp = compare(&base, &sets, &sources).unwrap();
    let names: Vec<&str> = cmp.sets.iter().map(|t| t.set.as_str()).collect();
    // No zoom or tilt recording: `all` keeps the sets the dataset has; naming one it lacks is an error.
    assert_eq!(names, ["folds", "novel", "holdout", "invariance:twist"]);
    let e = compare(&base, &EvalSet::parse_list("invariance:zoom").unwrap(), &sources).unwrap_err().to_string();
    assert!(e.contains("`invariance:zoom` has no scene"), "{e}");
    let wanted = [
        (EvalSet::Folds, vec!["ev-a (fold 0)", "ev-b (fold 1)", "ev-c (fold 2)"], vec![]),
        (EvalSet::Novel, vec!["ev-n"], vec![]),
        (EvalSet::Holdout, vec!["ev-h"], vec!["ev-s"]),
        (EvalSet::Invariance(None), vec!["ev-t"], vec![]),
    ];
    for (set, scenes, skipped) in wanted {
        let cmp = compare(&base, &[set], &sources).unwrap();
        let t = &cmp.sets[0];
        assert_eq!(t.scenes, scenes, "{}", t.set);
        assert_eq!(t.skipped.iter().map(|s| s.scene.as_str()).collect::<Vec<_>>(), skipped, "{}", t.set);
        assert_eq!(t.columns.iter().map(|c| c.name.as_str()).collect::<Vec<_>>(), ["truth", "chance"]);
        let (truth, chance) = (&t.columns[0], &t.columns[1]);
        assert!(truth.pairs > 0 && truth.summary.count > 0, "{}: {truth:?}", t.set);
        assert_eq!((truth.summary.mean_px, truth.summary.auc), (Some(0.0), Some(1.0)), "{}", t.set);
        assert_eq!(chance.summary.count, truth.summary.count);
        assert!(chance.summary.median_px.unwrap() > 20.0, "{}: {chance:?}", t.set);
        // Each column is the single-source evaluation of the set.
        let mut o = EvalOptions::new(out.path(), Source::Random { seed: 3 });
        o.selection = Selection::Set(set);
        let single = evaluate(&o).unwrap().report;
        assert_eq!(single.overall, chance.summary, "{}", t.set);
        assert_eq!(single.set.as_deref(), Some(set.name().as_str()));
        let md = cmp.markdown();
        assert!(md.starts_with(&format!("### {}\n", t.set)) && md.contains("| | truth | chance |"), "{md}");
        for s in &t.skipped {
            assert!(md.contains(&format!("Not evaluated: {}", s.scene)) && s.reason.contains("depth"), "{md}");
        }
    }
    // The fold set is what the default selection evaluates.
    let auto = evaluate(&EvalOptions::new(out.path(), Source::Random { seed: 3 })).unwrap().report;
    let folds = compare(&base, &[EvalSet::Folds], &sources).unwrap();
    assert_eq!(auto.overall, folds.sets[0].columns[1].summary);
    // The novel scene's table is its own: different frames from every fold scene's.
    let novel = MatchTable::from_npz(&std::fs::read(out.path().join("matches/ev-n.npz")).unwrap()).unwrap();
    let fold_a = MatchTable::from_npz(&std::fs::read(out.path().join("matches/ev-a.npz")).unwrap()).unwrap();
    assert_ne!(novel.uv_a, fold_a.uv_a);
    // JSON carries the same figures.
    let json: serde_json::Value = serde_json::to_value(&cmp).unwrap();
    assert_eq!(json["sets"][1]["set"], "novel");
    assert_eq!(json["sets"][1]["columns"][0]["summary"]["auc"], 1.0);
    // A set with no scene says which scenes there are.
    let other = tempfile::tempdir().unwrap();
    let rec2 = tempfile::tempdir().unwrap();
    dataset(rec2.path(), other.path());
    let mut o = EvalOptions::new(other.path(), Source::Truth);
    o.selection = Selection::Set(EvalSet::Novel);
    let e = evaluate(&o).unwrap_err().to_string();
    assert!(e.contains("`novel`") && e.contains("ev-a (fold)"), "{e}");
}

/// A fold scene whose recording gives one usable frame has no table: the
/// fold evaluation names it as not evaluated (the manifest's reason) and
/// evaluates the rest, instead of failing on `matches/<scene>.npz`.
#[test]
fn a_fold_scene_without_a_table_is_skipped_with_its_reason() {
    let rec = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    let s = donkit_tests::cells::moving(donkit_tests::cells::small_wrist());
    let mut specs: Vec<SceneSpec> =
        SCENES.iter().map(|&(id, path, seed)| SceneSpec::sequence(id, path, FRAMES, seed)).collect();
    specs.push(SceneSpec::sequence("ev-1", PathKind::Orbit, 1, 21));
    for (i, spec) in specs.iter_mut().enumerate() {
        spec.offset_ns = i as u64 * 3_600_000_000_000;
        write_scene(
            &SimScene::new(&s, spec),
            &rec.path().join(format!("{}.mcap", spec.id.as_str())),
            McapOptions::default(),
        )
        .unwrap();
    }
    let mut settings = settings();
    settings.folds = Some(4);
    run(&RunOptions { inputs: vec![rec.path().to_owned()], output: out.path().to_owned(), settings, progress: false })
        .unwrap();
    assert!(!out.path().join("matches/ev-1.npz").exists());
    let folds: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.path().join("folds.json")).unwrap()).unwrap();
    assert!(folds["folds"].as_array().unwrap().iter().any(|f| f["test"] == serde_json::json!(["ev-1"])), "{folds}");
    let report = eval_with(out.path(), Source::Truth, 1).report;
    assert_eq!(report.skipped.len(), 1, "{:?}", report.skipped);
    assert_eq!(report.skipped[0].scene, "ev-1");
    assert!(report.skipped[0].reason.contains("one frame"), "{}", report.skipped[0].reason);
    let scenes: Vec<&str> = report.scenes.iter().map(|s| s.scene.as_str()).collect();
    assert_eq!(scenes.len(), 3, "{scenes:?}");
    assert!(report.table().contains("not evaluated: ev-1"), "{}", report.table());
}
