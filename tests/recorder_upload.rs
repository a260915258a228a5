//! The recorder's upload (`[upload]`) against a real S3-compatible server
//! (Garage on loopback): finished files are uploaded, read back and only
//! then deleted; with the server killed (between files and in the middle
//! of one) recording goes on, the files stay pending and are counted, the
//! disk budget warns, and after the restart every pending file is
//! uploaded; a recorder process killed with uploads pending resumes them
//! at its next start. What reaches the bucket is checked message for
//! message against what the cell published.

use donkit_cell_tools::cell::{CellPublisher, PublishOptions, Published};
use donkit_recorder::config::RecorderConfig;
use donkit_recorder::daemon::{Recorder, SceneRequest};
use donkit_recorder::status::UploadStatus;
use donkit_recorder::upload::settings::UploadSettings;
use donkit_recorder::zconf::{free_port, SessionSpec};
use donkit_schemas::calib::Intrinsics;
use donkit_schemas::meta::SceneKind;
use donkit_sim::cell::{CellSettings, SceneSpec, SimScene};
use donkit_sim::motion::PathKind;
use donkit_tests::s3::Bucket;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn cell_settings() -> CellSettings {
    let mut s = CellSettings::default();
    s.wrist.intrinsics = Intrinsics::new(160, 120, 150.0, 151.0, 81.3, 58.9);
    s.bin.intrinsics = Intrinsics::new(162, 100, 148.0, 148.0, 80.6, 50.1);
    s
}

fn upload(url: String) -> UploadSettings {
    UploadSettings {
        url,
        keep_local: false,
        retry_initial_ms: 100,
        retry_max_ms: 400,
        pending_budget_bytes: 512 << 10,
        drain_timeout_s: 20,
    }
}

fn recorder_cfg(dir: &Path, upload: UploadSettings) -> RecorderConfig {
    RecorderConfig {
        output_dir: dir.to_owned(),
        flush_interval_ms: 200,
        status_interval_ms: 0,
        upload,
        ..RecorderConfig::default()
    }
}

/// Wait (at most two minutes) until the upload status satisfies `ok`.
fn wait_upload(rec: &Recorder, what: &str, ok: impl Fn(&UploadStatus) -> bool) -> UploadStatus {
    let t0 = Instant::now();
    loop {
        let s = rec.status().upload.expect("the upload is on");
        if ok(&s) {
            return s;
        }
        assert!(t0.elapsed() < Duration::from_mins(2), "waiting for {what}: {s:?}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Record `spec` as one scene and wait until its file is finished.
fn record(rec: &Recorder, cell: &mut CellPublisher, spec: &SceneSpec, kind: SceneKind) -> Published {
    record_with(&cell_settings(), rec, cell, spec, kind)
}

/// [`record`] in the cell of `settings`.
fn record_with(
    settings: &CellSettings,
    rec: &Recorder,
    cell: &mut CellPublisher,
    spec: &SceneSpec,
    kind: SceneKind,
) -> Published {
    let sim = SimScene::new(settings, spec);
    let before = rec.status().total(|t| t.recorded + t.duplicates);
    rec.start_scene(&SceneRequest::new(spec.id.as_str(), kind)).expect("start");
    let opts = PublishOptions { speed: 0.0, latch_period: Duration::from_hours(1), ..PublishOptions::default() };
    let p = cell.publish_scene(&sim, opts).expect("publish");
    let t0 = Instant::now();
    while rec.status().total(|t| t.recorded + t.duplicates) < before + p.messages.len() as u64 {
        assert!(t0.elapsed() < Duration::from_mins(1), "messages missing: {:?}", rec.status());
        std::thread::sleep(Duration::from_millis(20));
    }
    rec.stop_scene().expect("stop");
    rec.flush().expect("flush");
    p
}

fn object(b: &Bucket, rel: &str, dir: &Path) -> PathBuf {
    let local = dir.join(rel.replace('/', "_"));
    b.remote("").download(rel, &local).expect("download");
    local
}

fn hash(p: &Path) -> String {
    blake3::hash(&std::fs::read(p).expect("read")).to_hex().to_string()
}

/// A bucket whose client tries each request once (the uploader's own
/// backoff is what the test watches).
fn bucket(dir: &Path, name: &str) -> Bucket {
    let b = Bucket::start(dir, name);
    let mut o = b.options();
    o.insert(donkit_storage::MAX_ATTEMPTS.into(), "1".into());
    donkit_storage::configure_bucket(&b.url(""), o);
    b
}

#[test]
fn finished_files_are_uploaded_verified_and_survive_a_server_killed_mid_upload() {
    let dir = tempfile::tempdir().expect("temporary directory");
    let mut b = bucket(&dir.path().join("garage"), "cell-uploads");
    let rec_dir = dir.path().join("rec");
    let port = free_port();
    let cfg = recorder_cfg(&rec_dir, upload(b.url("recordings/cell-1")));
    let rec = Recorder::start(cfg, SessionSpec::loopback_peer(Some(port), &[]).build(None).expect("zenoh"))
        .expect("recorder");
    let mut cell = CellPublisher::open(SessionSpec::loopback_peer(None, &[port]).build(None).expect("zenoh"), "cell")
        .expect("cell");
    let got = dir.path().join("got");

    // 1. Uploaded, read back, deleted locally: every message in the bucket.
    let seq = record(&rec, &mut cell, &SceneSpec::sequence("seq-u", PathKind::Orbit, 12, 11), SceneKind::Sequence);
    let s = wait_upload(&rec, "the first upload", |s| s.uploaded_files == 1 && s.pending_files == 0);
    assert_eq!(s.uploaded, ["seq-u_000.mcap"]);
    assert!(!rec_dir.join("seq-u_000.mcap").exists(), "deleted once verified (keep_local = false)");
    assert_eq!(donkit_tests::check_exactly_once(&seq, &object(&b, "recordings/cell-1/seq-u_000.mcap", &got)), 0);

    // 2. The server down: recording goes on, the file stays, counted and warned.
    b.server.kill();
    let mut spec = SceneSpec::stills("stills-u", 5, 12);
    spec.repeat_every = 2;
    let stills = record(&rec, &mut cell, &spec, SceneKind::Stills);
    let s = wait_upload(&rec, "a failed attempt", |s| s.failures >= 2 && s.pending_files == 1);
    assert_eq!(s.oldest_pending.as_deref(), Some("stills-u_000.mcap"), "{s:?}");
    assert!(s.pending_bytes > 0 && s.budget_warning, "the budget warns before it is reached: {s:?}");
    assert!(
        s.last_error.as_deref().is_some_and(|e| e.contains("s3://cell-uploads/recordings/cell-1/stills-u_000.mcap")),
        "{s:?}"
    );
    assert!(rec_dir.join("stills-u_000.mcap").exists(), "nothing un-uploaded is deleted");
    b.server.restart().expect("restart");
    let s = wait_upload(&rec, "the pending upload", |s| s.uploaded_files == 2 && s.pending_files == 0);
    assert!(!s.budget_warning, "{s:?}");
    // Configurations 0, 2 and 4 were triggered twice: colour and depth skipped each time.
    assert_eq!(donkit_tests::check_exactly_once(&stills, &object(&b, "recordings/cell-1/stills-u_000.mcap", &got)), 6);

    // 3. The server killed in the middle of a large file's upload.
    let big = rec_dir.join("big_000.mcap");
    let mut bytes = vec![0u8; 96 << 20];
    let mut x = 0x9e37_79b9_7f4a_7c15_u64;
    for chunk in bytes.chunks_mut(8) {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        chunk.copy_from_slice(&x.to_le_bytes()[..chunk.len()]);
    }
    let want = blake3::hash(&bytes).to_hex().to_string();
    std::fs::write(rec_dir.join("big_000.tmp"), &bytes).expect("write");
    std::fs::rename(rec_dir.join("big_000.tmp"), &big).expect("rename");
    drop(bytes);
    let before = rec.status().upload.expect("upload").failures;
    wait_upload(&rec, "the large upload to begin", |s| s.uploading.as_deref() == Some("big_000.mcap"));
    b.server.kill();
    let s = wait_upload(&rec, "the interrupted upload to fail", |s| s.failures > before);
    assert_eq!(s.oldest_pending.as_deref(), Some("big_000.mcap"), "{s:?}");
    assert!(big.exists(), "nothing un-uploaded is deleted");
    b.server.restart().expect("restart");
    wait_upload(&rec, "the large upload", |s| s.uploaded_files == 3 && s.pending_files == 0);
    assert_eq!(hash(&object(&b, "recordings/cell-1/big_000.mcap", &got)), want);

    cell.close();
    let status = rec.shutdown();
    assert_eq!(status.errors, 0, "{status:?}");
    assert_eq!(status.total(|t| t.dropped), 0);
    let names: Vec<String> = b.remote("recordings/cell-1").list("").expect("list").into_iter().map(|o| o.rel).collect();
    assert_eq!(names, ["big_000.mcap", "seq-u_000.mcap", "stills-u_000.mcap"]);
}

/// A recorder process (started by `a_recorder_killed_…` with `--ignored
/// --exact`): records one scene with its store unreachable, says so, and
/// waits to be killed.
#[test]
#[ignore = "a recorder process, run and killed by the kill test"]
fn recorder_process_with_pending_uploads() {
    let var = |k: &str| std::env::var(k).unwrap_or_else(|_| panic!("{k} is set by the parent test"));
    let dir = PathBuf::from(var("REC_DIR"));
    let port = free_port();
    let rec = Recorder::start(
        recorder_cfg(&dir, upload(var("REC_URL"))),
        SessionSpec::loopback_peer(Some(port), &[]).build(None).expect("zenoh"),
    )
    .expect("recorder");
    let mut cell = CellPublisher::open(SessionSpec::loopback_peer(None, &[port]).build(None).expect("zenoh"), "cell")
        .expect("cell");
    record(&rec, &mut cell, &SceneSpec::sequence("seq-k", PathKind::Orbit, 10, 5), SceneKind::Sequence);
    wait_upload(&rec, "a failed attempt", |s| s.failures >= 1 && s.pending_files == 1);
    println!("PENDING seq-k_000.mcap");
    std::thread::sleep(Duration::from_hours(1));
}

#[test]
fn a_recorder_killed_with_uploads_pending_uploads_them_at_its_next_start() {
    let dir = tempfile::tempdir().expect("temporary directory");
    let mut b = bucket(&dir.path().join("garage"), "cell-killed");
    let rec_dir = dir.path().join("rec");
    std::fs::create_dir_all(&rec_dir).expect("mkdir");
    let url = b.url("recordings");
    b.server.kill();
    let mut cmd = std::process::Command::new(std::env::current_exe().expect("test binary"));
    cmd.args(["--ignored", "--exact", "recorder_process_with_pending_uploads", "--nocapture"])
        .env("REC_DIR", &rec_dir)
        .env("REC_URL", &url)
        .env("AWS_MAX_ATTEMPTS", "1")
        .stdout(std::process::Stdio::piped());
    let mut child = b.env(&mut cmd).spawn().expect("recorder process");
    let stdout = std::io::BufReader::new(child.stdout.take().expect("stdout"));
    let line = stdout.lines().map_while(Result::ok).find(|l| l.starts_with("PENDING"));
    child.kill().expect("SIGKILL");
    let _ = child.wait();
    assert_eq!(line.as_deref(), Some("PENDING seq-k_000.mcap"), "the child recorded its scene");
    let file = rec_dir.join("seq-k_000.mcap");
    let want = hash(&file);

    // The next start, the store back: the pending file goes up, counted.
    b.server.restart().expect("restart");
    let rec = Recorder::start(
        recorder_cfg(&rec_dir, upload(url)),
        SessionSpec::loopback_peer(Some(free_port()), &[]).build(None).expect("zenoh"),
    )
    .expect("recorder");
    let s = wait_upload(&rec, "the resumed upload", |s| s.uploaded_files == 1 && s.pending_files == 0);
    assert_eq!(s.uploaded, ["seq-k_000.mcap"]);
    assert!(!file.exists(), "deleted once verified");
    let status = rec.shutdown();
    assert_eq!(status.upload.expect("upload").failures, 0);
    assert_eq!(hash(&object(&b, "recordings/seq-k_000.mcap", &dir.path().join("got"))), want);
}

/// A scene id recorded again after its first file was uploaded and
/// deleted (keep_local = false), by a new recorder process: the new file
/// takes the next name, never the uploaded object's, and both objects hold
/// their own recording.
#[test]
fn a_scene_recorded_again_never_replaces_its_uploaded_object() {
    let dir = tempfile::tempdir().expect("temporary directory");
    let b = bucket(&dir.path().join("garage"), "cell-again");
    let rec_dir = dir.path().join("rec");
    let got = dir.path().join("got");
    let spec = SceneSpec::sequence("seq-r", PathKind::Orbit, 6, 31);
    let mut published = Vec::new();
    for run in 0..2 {
        let port = free_port();
        let cfg = recorder_cfg(&rec_dir, upload(b.url("recordings")));
        let rec = Recorder::start(cfg, SessionSpec::loopback_peer(Some(port), &[]).build(None).expect("zenoh"))
            .expect("recorder");
        let mut cell =
            CellPublisher::open(SessionSpec::loopback_peer(None, &[port]).build(None).expect("zenoh"), "cell")
                .expect("cell");
        published.push(record(&rec, &mut cell, &spec, SceneKind::Sequence));
        let s = wait_upload(&rec, "the upload", |s| s.uploaded_files == 1 && s.pending_files == 0);
        assert_eq!(s.uploaded, [format!("seq-r_00{run}.mcap")]);
        cell.close();
        let _ = rec.shutdown();
    }
    assert_eq!(
        std::fs::read_dir(&rec_dir)
            .expect("dir")
            .filter_map(Result::ok)
            .filter(|e| e.path().extension().is_some_and(|x| x == "mcap"))
            .count(),
        0
    );
    for (run, p) in published.iter().enumerate() {
        let file = object(&b, &format!("recordings/seq-r_00{run}.mcap"), &got);
        assert_eq!(donkit_tests::check_exactly_once(p, &file), 0, "run {run}");
    }
}

/// The demo's path through the bucket: the recorder uploads, preprocess
/// reads the bucket and writes the dataset to it (the bytes of a local run
/// on the recorder's own files), verify passes on the bucket, and the
/// Python package streams it item for item as the local dataset.
#[test]
fn the_cell_to_training_through_the_bucket() {
    let dir = tempfile::tempdir().expect("temporary directory");
    let b = bucket(&dir.path().join("garage"), "cell-demo");
    let rec_dir = dir.path().join("rec");
    let port = free_port();
    let cfg = recorder_cfg(&rec_dir, UploadSettings { keep_local: true, ..upload(b.url("recordings")) });
    let rec = Recorder::start(cfg, SessionSpec::loopback_peer(Some(port), &[]).build(None).expect("zenoh"))
        .expect("recorder");
    let mut cell = CellPublisher::open(SessionSpec::loopback_peer(None, &[port]).build(None).expect("zenoh"), "cell")
        .expect("cell");
    let specs = [
        SceneSpec::sequence("seq-a", PathKind::Orbit, 6, 1),
        SceneSpec::sequence("seq-b", PathKind::Zoom, 6, 2),
        SceneSpec::sequence("seq-c", PathKind::Orbit, 5, 3),
    ];
    // The cell of `donkit_tests::small_dataset`, whose settings give every scene its tables.
    for spec in &specs {
        record_with(&donkit_tests::cells::small(), &rec, &mut cell, spec, SceneKind::Sequence);
    }
    wait_upload(&rec, "three uploads", |s| s.uploaded_files == 3 && s.pending_files == 0);
    cell.close();
    let _ = rec.shutdown();

    let settings = donkit_tests::small_settings();
    let local = dir.path().join("local");
    let opts = |input: PathBuf, output: PathBuf| donkit_preprocess::dataset::RunOptions {
        inputs: vec![input],
        output,
        settings: settings.clone(),
        progress: false,
    };
    donkit_preprocess::dataset::run(&opts(rec_dir.clone(), local.clone())).expect("local run");
    // Every scene has its tables: the calibration re-sent at each file's
    // start (latched, with the last scene's stamp) hides no frame.
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(local.join("manifest.json")).expect("manifest")).expect("json");
    for (scene, spec) in manifest["scenes"].as_array().expect("scenes").iter().zip(&specs) {
        assert_eq!(scene["table_frames"], scene["frames"], "{}: {scene}", spec.id.as_str());
        assert!(local.join(format!("matches/{}.npz", spec.id.as_str())).is_file());
    }
    let ds = b.remote("datasets/v1");
    let work = dir.path().join("work");
    donkit_preprocess::dataset::publish::run_to_bucket(&opts(PathBuf::from(b.url("recordings")), work), &ds)
        .expect("bucket run");
    donkit_tests::s3::assert_same(
        &donkit_tests::s3::bucket_bytes(&ds),
        &donkit_tests::s3::local_bytes(&local),
        "bucket to bucket",
    );

    let cache = donkit_fetch::CacheOptions { root: dir.path().join("cache"), budget_bytes: u64::MAX };
    let url = b.url("datasets/v1");
    let (mirror, _) = donkit_dataset_tools::remote::local_dataset(
        Path::new(&url),
        donkit_dataset_tools::remote::Need::Everything,
        &cache,
    )
    .expect("mirror");
    let report = donkit_dataset_tools::verify::verify(&mirror).expect("verify");
    assert!(report.problems.is_empty(), "{:?}", report.problems);

    let mut cmd = std::process::Command::new(donkit_tests::python());
    cmd.arg(donkit_tests::workspace_root().join("tests/python/check_bucket.py")).args([
        "serve",
        &url,
        local.to_str().expect("utf-8"),
        dir.path().join("py-cache").to_str().expect("utf-8"),
        "100000000",
    ]);
    let out = b.env(&mut cmd).output().expect("python");
    assert!(out.status.success(), "check_bucket.py: {}", String::from_utf8_lossy(&out.stderr));
}
