//! The pipeline on a real S3-compatible server (Garage on loopback):
//! recordings read from the bucket by range, the dataset written to it
//! with its manifest last, byte for byte the dataset of a local run; a
//! second run with an empty work directory reuses the bucket's dataset
//! and sends nothing; four partition workers, each its own process with
//! the credentials in its environment, plus `merge` on the one bucket give
//! the same bytes; wrong credentials and a bucket that refuses writes are
//! clear errors that leave no manifest behind.

use donkit_format::manifest::Manifest;
use donkit_preprocess::dataset::publish::{merge_in_bucket, partition_to_bucket, run_to_bucket};
use donkit_preprocess::dataset::{Partition, RunOptions};
use donkit_tests::s3::{assert_same, bucket_bytes, local_bytes, Bucket};
use std::path::{Path, PathBuf};

fn opts(inputs: &str, work: &Path, settings: &donkit_preprocess::settings::ShardSettings) -> RunOptions {
    RunOptions {
        inputs: vec![PathBuf::from(inputs)],
        output: work.to_owned(),
        settings: settings.clone(),
        progress: false,
    }
}

/// A partition worker in a process of its own (started by
/// `four_partition_processes_…` with `--ignored --exact`): its inputs,
/// output, partition and settings come from the environment, and its
/// credentials from the standard `AWS_*` variables.
#[test]
#[ignore = "a partition worker, run in its own process by the partition test"]
fn partition_worker_process() {
    let var = |k: &str| std::env::var(k).unwrap_or_else(|_| panic!("{k} is set by the parent test"));
    let settings = serde_json::from_str(&var("WORKER_SETTINGS")).expect("settings");
    let part: Partition = var("WORKER_PARTITION").parse().expect("I/N");
    let Ok(donkit_storage::Location::Remote(out)) = donkit_storage::Location::parse(&var("WORKER_OUTPUT")) else {
        panic!("an s3:// output")
    };
    let work = tempfile::tempdir().expect("work directory");
    let (r, _) =
        partition_to_bucket(&opts(&var("WORKER_INPUT"), work.path(), &settings), part, &out).expect("partition");
    println!("worker {}/{}: {} units", part.index, part.count, r.units_owned);
}

#[test]
fn a_dataset_from_and_to_a_bucket_equals_the_local_run_and_partitions_merge_to_the_same_bytes() {
    let dir = tempfile::tempdir().expect("temporary directory");
    let (rec, local_ds) = donkit_tests::small_dataset(dir.path());
    let local = local_bytes(&local_ds);
    let settings = Manifest::from_json(&local[donkit_format::layout::MANIFEST]).expect("manifest").settings;
    let b = Bucket::start(&dir.path().join("garage"), "cell-data");

    // The recordings, as the recorder's upload leaves them.
    let recordings = b.remote("recordings");
    let mut names: Vec<PathBuf> = std::fs::read_dir(&rec).expect("rec").map(|e| e.expect("entry").path()).collect();
    names.sort();
    for p in &names {
        recordings.upload_file(p, &p.file_name().expect("name").to_string_lossy()).expect("upload");
    }

    // From the bucket to the bucket: the local run's bytes, manifest included.
    let ds = b.remote("datasets/v1");
    let work = tempfile::tempdir().expect("work");
    let (m, sent) = run_to_bucket(&opts(&b.url("recordings"), work.path(), &settings), &ds).expect("bucket run");
    assert_eq!(sent.uploaded, m.outputs.len(), "every file sent once");
    assert_same(&bucket_bytes(&ds), &local, "bucket run");

    // Again with an empty work directory: the bucket's dataset is reused, nothing is sent.
    let work = tempfile::tempdir().expect("work");
    let (m2, sent) = run_to_bucket(&opts(&b.url("recordings"), work.path(), &settings), &ds).expect("rerun");
    assert!(m2.scenes.iter().all(|e| e.reused), "every scene reused");
    assert_eq!((sent.uploaded, sent.unchanged, sent.removed), (0, m.outputs.len(), 0));
    assert_same(&bucket_bytes(&ds), &local, "rerun");

    // Four partition workers, separate processes with the credentials in
    // their environment, then `merge` on the bucket.
    let parts_url = b.url("datasets/parts");
    let workers: Vec<std::process::Child> = (0..4)
        .map(|i| {
            let mut cmd = std::process::Command::new(std::env::current_exe().expect("test binary"));
            cmd.args(["--ignored", "--exact", "partition_worker_process", "--nocapture"])
                .env("WORKER_SETTINGS", serde_json::to_string(&settings).expect("json"))
                .env("WORKER_PARTITION", format!("{i}/4"))
                .env("WORKER_INPUT", b.url("recordings"))
                .env("WORKER_OUTPUT", &parts_url)
                .stdout(std::process::Stdio::piped());
            b.env(&mut cmd).spawn().expect("worker")
        })
        .collect();
    for w in workers {
        let out = w.wait_with_output().expect("worker ran");
        assert!(out.status.success(), "worker: {}", String::from_utf8_lossy(&out.stdout));
        assert!(String::from_utf8_lossy(&out.stdout).contains("1 passed"), "the worker ran its partition");
    }
    let parts = b.remote("datasets/parts");
    assert!(parts.get_opt("manifest.json").expect("get").is_none(), "no manifest before the merge");
    let work = tempfile::tempdir().expect("work");
    merge_in_bucket(work.path(), &parts).expect("merge");
    assert_same(&bucket_bytes(&parts), &local, "partitions + merge");
}

#[test]
fn wrong_credentials_and_a_bucket_that_refuses_writes_are_clear_errors_and_leave_no_manifest() {
    let dir = tempfile::tempdir().expect("temporary directory");
    let (rec, local_ds) = donkit_tests::small_dataset(dir.path());
    let settings =
        Manifest::from_json(&std::fs::read(local_ds.join("manifest.json")).expect("manifest")).expect("parse").settings;
    let b = Bucket::start(&dir.path().join("garage"), "refusing");
    let reader = b.server.create_key("reader").expect("key");
    b.server.allow("refusing", &reader, false).expect("allow");

    // A key that may read but not write: the first upload is refused, by name.
    donkit_storage::configure_bucket("s3://refusing", b.server.options(&reader));
    let Ok(donkit_storage::Location::Remote(ds)) = donkit_storage::Location::parse("s3://refusing/ds") else {
        panic!("s3 URL")
    };
    let work = tempfile::tempdir().expect("work");
    let e = run_to_bucket(&opts(&rec.display().to_string(), work.path(), &settings), &ds).unwrap_err();
    let text = e.to_string();
    assert!(text.contains("s3://refusing/ds/") && text.contains("refused by the store"), "{text}");

    // Wrong keys: refused when the recordings are listed.
    let mut wrong = b.options();
    wrong.insert("aws_secret_access_key".into(), "f".repeat(64));
    donkit_storage::configure_bucket("s3://refusing", wrong);
    let work = tempfile::tempdir().expect("work");
    let e = run_to_bucket(&opts("s3://refusing/recordings", work.path(), &settings), &ds).unwrap_err();
    let text = e.to_string();
    assert!(text.contains("s3://refusing/recordings") && text.contains("refused by the store"), "{text}");

    // Nothing half-written is marked complete: no manifest in the bucket.
    donkit_storage::configure_bucket("s3://refusing", b.options());
    assert!(b.remote("ds").get_opt("manifest.json").expect("get").is_none());
}
