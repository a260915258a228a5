//! `donkit-demo --bucket`, the binary, against a real S3-compatible server
//! (Garage on loopback, its keys only in the child's `AWS_*`): the recorder
//! uploads every scene, preprocess reads the bucket and writes the dataset
//! to it, verify passes there; the dataset's bytes equal a local run's on
//! the demo's own recordings. And `--local-store` starts a store of its own.

use donkit_cell_tools::s3server::{garage_binary, S3Server};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The demo at a small scale: 3 wrist scenes of 6 frames, 3 folds.
fn demo(out: &Path, extra: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_donkit-demo"));
    cmd.arg("--out").arg(out);
    cmd.args(["--sequences", "3", "--frames", "6", "--stills", "2", "--folds", "3"]).args(extra);
    // No profile or keys of the machine's.
    for k in ["AWS_PROFILE", "AWS_CONFIG_FILE", "AWS_SHARED_CREDENTIALS_FILE"] {
        cmd.env_remove(k);
    }
    cmd
}

fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut todo = vec![dir.to_owned()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).expect("read_dir").filter_map(Result::ok) {
            let p = e.path();
            if p.is_dir() {
                todo.push(p);
            } else {
                let rel = p.strip_prefix(dir).expect("under dir").display().to_string();
                out.insert(rel, std::fs::read(&p).expect("read"));
            }
        }
    }
    out
}

#[test]
fn the_demo_through_a_bucket_gives_the_local_runs_bytes() {
    let dir = tempfile::tempdir().expect("temporary directory");
    let server = S3Server::start(&garage_binary(&workspace_root()), &dir.path().join("garage")).expect("garage");
    server.create_bucket("lab").expect("bucket");
    let key = server.create_key("demo-test").expect("key");
    server.allow("lab", &key, true).expect("allow");

    let out = dir.path().join("out");
    let mut cmd = demo(&out, &["--bucket", "s3://lab/cell-1"]);
    cmd.envs(server.env(&key));
    let run = cmd.output().expect("donkit-demo");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "donkit-demo --bucket: {}\n{stdout}", String::from_utf8_lossy(&run.stderr));
    // 3 wrist scenes, the stills, 3 invariance, 2 novel and 1 held-out scene.
    assert!(stdout.contains("uploaded 10 files"), "{stdout}");
    assert!(stdout.contains("verify s3://lab/cell-1/dataset: 0 problems"), "{stdout}");

    // The bucket's recordings are the recorder's files; its dataset is what
    // a local run on them writes, manifest included.
    let remote = |rel: &str| {
        let url = format!("s3://lab/cell-1/{rel}");
        donkit_storage::Location::parse_with(&url, &server.options(&key)).expect("url").remote().cloned().expect("s3")
    };
    let bucket = |rel: &str| -> BTreeMap<String, Vec<u8>> {
        let r = remote(rel);
        r.list("").expect("list").into_iter().map(|o| (o.rel.clone(), r.get(&o.rel).expect("get").to_vec())).collect()
    };
    let recordings = files(&out.join("recordings"));
    let uploaded = bucket("recordings");
    assert_eq!(uploaded.len(), 10);
    for (name, bytes) in &uploaded {
        assert!(recordings.get(name) == Some(bytes), "recordings/{name} differs from the recorder's file");
    }
    let local = out.join("local-dataset");
    let settings = donkit_preprocess::settings::ShardSettings {
        seed: 7,
        pairs: donkit_preprocess::settings::Pairs::Fixed(8),
        folds: Some(3),
        samples_per_shard: 64,
        ..Default::default()
    };
    donkit_preprocess::dataset::run(&donkit_preprocess::dataset::RunOptions {
        inputs: vec![out.join("recordings")],
        output: local.clone(),
        settings,
        progress: false,
    })
    .expect("local run");
    let (got, want) = (bucket("dataset"), files(&local));
    assert_eq!(got.keys().collect::<Vec<_>>(), want.keys().collect::<Vec<_>>());
    for (name, bytes) in &got {
        assert!(*bytes == want[name], "dataset/{name} differs from the local run's");
    }
    // Every wrist scene has its match table (the recorder's latched calibration hides none).
    for s in ["wrist-00", "wrist-01", "wrist-02"] {
        assert!(got.contains_key(&format!("matches/{s}.npz")), "{s}");
    }

    // A second run on the same prefix is refused before it records:
    // the earlier recordings would enter its dataset.
    let mut again = demo(&out, &["--bucket", "s3://lab/cell-1"]);
    again.envs(server.env(&key));
    let again = again.output().expect("donkit-demo");
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(!again.status.success(), "a second run on the prefix");
    assert!(stderr.contains("s3://lab/cell-1/recordings already holds 10 objects"), "{stderr}");
    assert_eq!(bucket("recordings"), uploaded, "the bucket is untouched");
}

#[test]
fn local_store_serves_the_demo_on_a_garage_of_its_own() {
    let dir = tempfile::tempdir().expect("temporary directory");
    let out = dir.path().join("out");
    let mut cmd = demo(&out, &["--bucket", "s3://demo/cell", "--local-store"]);
    cmd.env("DONKIT_GARAGE", garage_binary(&workspace_root()));
    for k in ["AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY", "AWS_ENDPOINT_URL", "AWS_REGION"] {
        cmd.env_remove(k);
    }
    let run = cmd.output().expect("donkit-demo");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "donkit-demo --local-store: {}\n{stdout}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("object store: Garage at http://127.0.0.1:"), "{stdout}");
    assert!(stdout.contains("verify s3://demo/cell/dataset: 0 problems"), "{stdout}");
    // Run again in the same directory: a fresh store, and the recordings
    // afresh (one file a scene, not the earlier run's beside this one's).
    let mut cmd = demo(&out, &["--bucket", "s3://demo/cell", "--local-store"]);
    cmd.env("DONKIT_GARAGE", garage_binary(&workspace_root()));
    let run = cmd.output().expect("donkit-demo");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "a second run: {}\n{stdout}", String::from_utf8_lossy(&run.stderr));
    assert!(stdout.contains("removing the previous run's recordings"), "{stdout}");
    let names: Vec<String> = files(&out.join("recordings"))
        .into_keys()
        .filter(|n| Path::new(n).extension().is_some_and(|x| x == "mcap"))
        .collect();
    assert_eq!(names.len(), 10, "{names:?}");
    assert!(names.iter().all(|n| n.ends_with("_000.mcap")), "{names:?}");
    // A URL it cannot serve is refused before anything is recorded.
    let bad = demo(&dir.path().join("bad"), &["--bucket", "gs://demo/cell", "--local-store"]).output().expect("run");
    let stderr = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success() && stderr.contains("--local-store serves an s3://NAME/"), "{stderr}");
    assert!(!dir.path().join("bad/recordings").read_dir().is_ok_and(|mut d| d.next().is_some()));
}
