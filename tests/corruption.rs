//! Damaged datasets through every dataset tool: truncations, bit flips and
//! zeroed runs in every kind of file of a dataset (manifest, frame tables,
//! wids index, folds, shards, match and geometric tables), 150 corrupted
//! copies, each through `verify`, `evaluate` and `inspect`.
//!
//! Must hold: no tool panics or hangs (a watchdog aborts a case after 120 s);
//! `verify` reports every corrupted file by name. The one exception the
//! format allows is a bit flip in the manifest that leaves it valid JSON of
//! the same shape (a digit of a count, a letter of a name): the manifest
//! has no checksum of its own, so such a flip is reported when it breaks a
//! cross-check (a hash, a count, a path) and may otherwise pass; the test
//! counts those cases and prints them.

use donkit_dataset_tools::inspect::{inspect, InspectOptions};
use donkit_dataset_tools::verify::verify;
use donkit_eval::{evaluate, EvalOptions, Source};
use donkit_tests::damage::{guarded, quiet_panics_in_cases, Gen, Watchdog};
use std::time::Duration;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Damage {
    Truncate,
    Flip,
    Zero,
}

fn damage(g: &mut Gen, kind: Damage, b: &[u8]) -> Vec<u8> {
    let mut v = b.to_vec();
    match kind {
        Damage::Truncate => v.truncate(g.below(v.len())),
        Damage::Flip => {
            for _ in 0..=g.below(3) {
                let i = g.below(v.len());
                v[i] ^= 1 << g.below(8);
            }
        }
        Damage::Zero => {
            let i = g.below(v.len());
            let n = (1 + g.below(256)).min(v.len() - i);
            v[i..i + n].fill(0);
        }
    }
    v
}

#[test]
fn corrupted_datasets_are_reported_and_never_crash_a_tool() {
    let dir = tempfile::tempdir().unwrap();
    let (_rec, ds) = donkit_tests::small_dataset(dir.path());
    assert!(verify(&ds).unwrap().is_clean(), "the pristine dataset verifies");
    let files: Vec<String> = {
        let m = donkit_format::read::Dataset::open(&ds).unwrap().manifest().unwrap();
        let mut f: Vec<String> = m.outputs.iter().map(|o| o.path.clone()).collect();
        f.push("manifest.json".into());
        f
    };
    for kind in ["shards/", "frames/", "matches/", "geometric/", "shards/index.json", "folds.json", "manifest.json"] {
        assert!(files.iter().any(|f| f.starts_with(kind)), "the dataset has a {kind} file");
    }
    quiet_panics_in_cases();
    let watchdog = Watchdog::new(Duration::from_mins(2), "corruption");
    let out = tempfile::tempdir().unwrap();
    let opts = InspectOptions {
        dataset: ds.clone(),
        table_rows: 1,
        mcap: Some(out.path().join("i.mcap")),
        sheet: Some(out.path().join("i.png")),
        tile_height: 48,
        ..InspectOptions::default()
    };
    // The tools do their whole job on the pristine dataset.
    assert!(evaluate(&EvalOptions::new(&ds, Source::Truth)).unwrap().report.overall.count > 0);
    assert!(!inspect(&opts).unwrap().steps.is_empty());
    let mut g = Gen(0x0c0f_fee0_2026_1217);
    let (mut cases, mut panics, mut unreported, mut manifest_missed) = (0, Vec::new(), Vec::new(), Vec::new());
    let (mut eval_errors, mut inspect_errors) = (0, 0);
    let kinds = [Damage::Truncate, Damage::Flip, Damage::Zero];
    while cases < 150 {
        let rel = &files[cases % files.len()];
        let kind = kinds[(cases / files.len()) % 3];
        let path = ds.join(rel);
        let original = std::fs::read(&path).unwrap();
        let bad = damage(&mut g, kind, &original);
        if bad == original {
            continue;
        }
        std::fs::write(&path, &bad).unwrap();
        watchdog.start();
        let label = format!("case {cases}: {kind:?} of {rel} ({} → {} bytes)", original.len(), bad.len());
        match guarded(|| verify(&ds)) {
            Err(msg) => panics.push(format!("{label}: verify panicked: {msg}")),
            Ok(Err(e)) => unreported.push(format!("{label}: verify could not start: {e}")),
            Ok(Ok(report)) => {
                let named = !report.problems_of(rel).is_empty();
                if rel == "manifest.json" && !named && !report.is_clean() {
                    // Reported through the file whose entry it damaged.
                } else if rel == "manifest.json" && report.is_clean() {
                    manifest_missed.push(label.clone());
                } else if !named {
                    unreported.push(format!("{label}: verify does not name it ({} problems)", report.problems.len()));
                }
            }
        }
        match guarded(|| evaluate(&EvalOptions::new(&ds, Source::Truth))) {
            Err(msg) => panics.push(format!("{label}: evaluate panicked: {msg}")),
            Ok(r) => eval_errors += usize::from(r.is_err()),
        }
        match guarded(|| inspect(&opts)) {
            Err(msg) => panics.push(format!("{label}: inspect panicked: {msg}")),
            Ok(r) => inspect_errors += usize::from(r.is_err()),
        }
        watchdog.stop();
        std::fs::write(&path, &original).unwrap();
        cases += 1;
    }
    println!(
        "{cases} corrupted copies over {} files: {} panics, {} unreported, {} manifest flips undetected; \
         evaluate reported an error on {eval_errors}, inspect on {inspect_errors}",
        files.len(),
        panics.len(),
        unreported.len(),
        manifest_missed.len()
    );
    for m in &manifest_missed {
        println!("  undetected: {m}");
    }
    assert!(panics.is_empty(), "tools panicked:\n{}", panics.join("\n"));
    assert!(unreported.is_empty(), "verify missed damage:\n{}", unreported.join("\n"));
    assert!(verify(&ds).unwrap().is_clean(), "restored");
}
