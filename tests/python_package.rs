//! The Python package `donkit` (python/), used from Python on a dataset made
//! with `--render-views` and `--folds`: `tests/python/check_package.py`
//! checks it against tarfile, Pillow and numpy (and torchvision and torch's
//! DataLoader where they are installed); here its evaluation is compared
//! with the Rust one.

use donkit_eval::{evaluate, EvalOptions, Source};

#[test]
fn the_python_package_serves_what_the_dataset_holds() {
    let probe = std::process::Command::new(donkit_tests::python()).args(["-c", "import donkit"]).output().unwrap();
    assert!(
        probe.status.success(),
        "the venv has no `donkit` package: `bash .ci/test-all` installs it (or `pip install ./python`):\n{}",
        String::from_utf8_lossy(&probe.stderr)
    );
    let dir = tempfile::tempdir().unwrap();
    let (_rec, ds) = donkit_tests::small_dataset_with(dir.path(), |s| {
        s.render_views = true;
        // Enough rows per geometric pair to compare colours through the augmented views.
        s.tables.geometric_correspondences = 64;
    });
    let scratch = dir.path().join("scratch");
    std::fs::create_dir_all(&scratch).unwrap();
    let r = donkit_tests::run_python("check_package.py", &[&ds, &scratch]);
    println!("{r:#}");
    // 3 scenes of 6, 6 and 5 frames, 2 pairs each.
    assert_eq!(r["views"], 34, "{r}");
    for kind in ["loader_synthetic", "loader_geometric"] {
        let items = r[kind]["items"].as_u64().unwrap();
        assert!(items > 0, "{r}");
        assert_eq!(r[kind]["fork"].as_u64(), Some(items), "{kind}: {r}");
        assert_eq!(r[kind]["spawn"].as_u64(), Some(items), "{kind}: {r}");
    }
    for method in ["fork", "spawn"] {
        // One buffer kept to the end, one reused by every later batch.
        assert_eq!(r["collate"][method]["buffers"], 2, "{}", r["collate"]);
        assert!(r["collate"][method]["batches"].as_u64() >= Some(3), "{}", r["collate"]);
    }
    assert_eq!(r["fresh"]["epochs_differ"], r["fresh"]["items"]);
    assert!(r["geometric_aug"]["views_compared"].as_u64() > Some(0), "{r}");
    assert_eq!(r["geometric_aug"]["fresh_items"], r["loader_geometric"]["items"], "fold 0's training pairs: {r}");
    assert_eq!(r["geometric_aug"]["epochs_differ"], r["geometric_aug"]["fresh_items"], "{r}");
    for how in ["header", "truncated"] {
        assert!(r["damage"][how].as_str().unwrap().contains("-000000.tar"), "{r}");
    }
    assert_eq!(r["format_version"], donkit_format::FORMAT_VERSION);
    let ev = evaluate(&EvalOptions::new(&ds, Source::Random { seed: 3 })).unwrap();
    assert_eq!(r["evaluate_random_3"], serde_json::to_value(&ev.report).unwrap(), "the evaluate binary's figures");
    assert_eq!(r["sets"]["errors"], serde_json::json!(["all", "nope"]), "{}", r["sets"]);
    assert_eq!(r["sets"]["fold_set_scenes"], ev.report.scenes.len(), "{}", r["sets"]);
}
