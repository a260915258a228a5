//! The training side on a real S3-compatible server (Garage on loopback):
//! `verify`, `evaluate` and `inspect` take the bucket's URL and give the
//! local figures; verify on the bucket finds a replaced shard and a stray
//! file; the Python package streams the bucket's dataset item for item as
//! the local copy, through a bounded cache, every item once across forked
//! workers and ranks; a shard deleted under a reader is a clear error.

use donkit_dataset_tools::remote::{local_dataset, Need};
use donkit_dataset_tools::verify::verify;
use donkit_fetch::CacheOptions;
use donkit_format::manifest::Manifest;
use donkit_tests::s3::Bucket;
use std::path::{Path, PathBuf};

fn cache(dir: &Path) -> CacheOptions {
    CacheOptions { root: dir.to_owned(), budget_bytes: u64::MAX }
}

fn python(b: &Bucket, args: &[&str]) -> (bool, serde_json::Value, String) {
    let mut cmd = std::process::Command::new(donkit_tests::python());
    cmd.arg(donkit_tests::workspace_root().join("tests/python/check_bucket.py")).args(args);
    let out = b.env(&mut cmd).output().expect("running python");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let v = serde_json::from_str(stdout.lines().last().unwrap_or("null")).unwrap_or(serde_json::Value::Null);
    (out.status.success(), v, stderr)
}

#[test]
fn the_training_side_reads_a_bucket_as_it_reads_a_directory() {
    let dir = tempfile::tempdir().expect("temporary directory");
    let (_rec, local) = donkit_tests::small_dataset(dir.path());
    let manifest = Manifest::from_json(&std::fs::read(local.join("manifest.json")).expect("manifest")).expect("parse");
    let b = Bucket::start(&dir.path().join("garage"), "training");
    let remote = b.remote("datasets/v1");
    donkit_preprocess::dataset::publish::publish(&local, &remote, &manifest).expect("publish");
    let url = b.url("datasets/v1");

    // verify on the bucket: clean, every file checked.
    let (mirror, note) =
        local_dataset(Path::new(&url), Need::Everything, &cache(&dir.path().join("c1"))).expect("mirror");
    assert!(note.expect("a URL is fetched").contains(&url));
    let clean = verify(&mirror).expect("verify");
    assert!(clean.problems.is_empty(), "{:?}", clean.problems);
    let local_report = verify(&local).expect("verify local");
    let figures = |s: String| s.split_once(": ").map(|(_, f)| f.to_owned()).expect("path: figures");
    assert_eq!(
        figures(clean.summary()),
        figures(local_report.summary()),
        "the bucket's dataset checks as the local one"
    );

    // evaluate on the bucket: the local figures.
    let (listed, _) = local_dataset(Path::new(&url), Need::Listed, &cache(&dir.path().join("c2"))).expect("fetch");
    let eval = |ds: &Path| {
        let ev = donkit_eval::evaluate(&donkit_eval::EvalOptions::new(ds, donkit_eval::Source::Random { seed: 5 }))
            .expect("evaluate");
        serde_json::to_value(&ev.report).expect("json")
    };
    assert_eq!(eval(&listed), eval(&local));

    // inspect on the bucket: the same steps as on the local dataset.
    let inspect = |ds: PathBuf, out: &Path| {
        let opts = donkit_dataset_tools::inspect::InspectOptions {
            dataset: ds,
            sheet: Some(out.to_owned()),
            ..Default::default()
        };
        let s = donkit_dataset_tools::inspect::inspect(&opts).expect("inspect");
        s.steps.iter().map(|st| (st.kind.clone(), st.keys.clone(), st.points)).collect::<Vec<_>>()
    };
    let (sheet_r, sheet_l) = (dir.path().join("r.png"), dir.path().join("l.png"));
    assert_eq!(inspect(listed.clone(), &sheet_r), inspect(local.clone(), &sheet_l));
    assert_eq!(std::fs::read(&sheet_r).expect("sheet"), std::fs::read(&sheet_l).expect("sheet"));

    // A directory that is not a dataset (predictions, descriptor images):
    // every object under the prefix, as the bucket holds it.
    let preds = b.remote("predictions");
    preds.put("fold0/seq-a.npy", vec![1u8, 2, 3].into()).expect("put");
    preds.put("fold1/seq-b.npy", vec![4u8; 5000].into()).expect("put");
    let (dir_p, _) =
        donkit_dataset_tools::remote::local_dir(Path::new(&b.url("predictions")), &cache(&dir.path().join("c4")))
            .expect("fetch");
    assert_eq!(std::fs::read(dir_p.join("fold0/seq-a.npy")).expect("read"), [1, 2, 3]);
    assert_eq!(std::fs::read(dir_p.join("fold1/seq-b.npy")).expect("read"), [4u8; 5000]);

    // The Python package: item for item, a bounded cache, forked consumers.
    let shards: Vec<&donkit_format::manifest::OutputFile> =
        manifest.outputs.iter().filter(|o| donkit_fetch::is_shard(&o.path)).collect();
    assert!(shards.len() >= 4, "enough shards to evict: {}", shards.len());
    let budget = shards.iter().map(|o| o.size).max().expect("shards") * 2;
    let pycache = dir.path().join("py-cache");
    let args = ["serve", &url, local.to_str().expect("utf-8"), pycache.to_str().expect("utf-8"), &budget.to_string()];
    let (ok, v, err) = python(&b, &args);
    assert!(ok, "check_bucket.py serve failed:\n{err}");
    println!("{v}");
    assert!(v["items"].as_u64() > Some(0) && v["forked"] == v["items"], "{v}");

    // A replaced shard and a stray file: verify on the bucket reports both.
    let victim = &shards[1].path;
    let mut bytes = remote.get(victim).expect("get").to_vec();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x5a;
    remote.put(victim, bytes.into()).expect("put");
    remote.put("shards/stray.tar", vec![0u8; 1024].into()).expect("put");
    let (mirror, _) = local_dataset(Path::new(&url), Need::Everything, &cache(&dir.path().join("c1"))).expect("mirror");
    let damaged = verify(&mirror).expect("verify");
    let text: Vec<String> = damaged.problems.iter().map(ToString::to_string).collect();
    assert!(text.iter().any(|p| p.contains(victim.as_str())), "{text:?}");
    assert!(text.iter().any(|p| p.contains("stray.tar")), "{text:?}");
    // The listed fetch refuses the replaced shard, naming its URL.
    let e = local_dataset(Path::new(&url), Need::Listed, &cache(&dir.path().join("c3"))).unwrap_err();
    assert!(e.to_string().contains(&remote.url(victim)), "{e}");

    // A shard deleted under a reader: a DatasetError with the object's URL.
    remote.delete(victim).expect("delete");
    let fresh = dir.path().join("py-cache-2");
    let (ok, v, err) = python(&b, &["deleted", &url, fresh.to_str().expect("utf-8")]);
    assert!(ok, "check_bucket.py deleted failed:\n{err}");
    let msg = v["error"].as_str().unwrap_or_default();
    assert!(msg.contains(&remote.url(victim)) && msg.contains("no such object"), "{msg}");
}
