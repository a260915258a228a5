//! Shared helpers of the integration tests: reading MCAP files back with
//! the `mcap` crate, and running the independent Python readers in the
//! project's venv (created on first use by `.ci/python-env`).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

/// The workspace root.
#[must_use]
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("tests/ has a parent").to_path_buf()
}

/// The venv's Python: `$DONKIT_PYTHON`, or the one `.ci/python-env` creates.
///
/// # Panics
/// If the venv cannot be created: the interop checks are part of the
/// suite, not optional.
#[must_use]
pub fn python() -> PathBuf {
    if let Ok(p) = std::env::var("DONKIT_PYTHON") {
        return PathBuf::from(p);
    }
    let root = workspace_root();
    let out = Command::new("bash").arg(root.join(".ci/python-env")).output().expect("running .ci/python-env");
    assert!(out.status.success(), ".ci/python-env failed: {}", String::from_utf8_lossy(&out.stderr));
    PathBuf::from(String::from_utf8(out.stdout).expect("utf-8 path").trim())
}

/// Run `tests/python/<script>` with `args` in the venv; returns its stdout
/// parsed as JSON.
///
/// # Panics
/// If the script fails.
#[must_use]
pub fn run_python(script: &str, args: &[&Path]) -> serde_json::Value {
    let out = Command::new(python())
        .arg(workspace_root().join("tests/python").join(script))
        .args(args)
        .output()
        .expect("running python");
    assert!(out.status.success(), "{script} failed ({}):\n{}", out.status, String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("the script prints JSON")
}

/// One message read back.
#[derive(Debug, Clone)]
pub struct ReadMessage {
    /// Topic.
    pub topic: String,
    /// Schema name (empty without schema).
    pub schema: String,
    /// Message encoding of the channel.
    pub encoding: String,
    /// log_time, ns.
    pub log_time: u64,
    /// publish_time, ns.
    pub publish_time: u64,
    /// Bytes.
    pub data: Vec<u8>,
}

/// A whole MCAP file read with the `mcap` crate: messages in file order and
/// metadata records by name.
///
/// # Panics
/// On an unreadable file.
#[must_use]
pub fn read_mcap(path: &Path) -> (Vec<ReadMessage>, BTreeMap<String, BTreeMap<String, String>>) {
    let buf = std::fs::read(path).expect("reading the file");
    let summary = mcap::Summary::read(&buf).expect("summary parses").expect("file has a summary");
    let mut meta = BTreeMap::new();
    for idx in &summary.metadata_indexes {
        let m = mcap::read::metadata(&buf, idx).expect("metadata record");
        meta.insert(m.name, m.metadata);
    }
    let msgs = mcap::MessageStream::new(&buf)
        .expect("message stream")
        .map(|m| {
            let m = m.expect("message decodes");
            ReadMessage {
                topic: m.channel.topic.clone(),
                schema: m.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
                encoding: m.channel.message_encoding.clone(),
                log_time: m.log_time,
                publish_time: m.publish_time,
                data: m.data.into_owned(),
            }
        })
        .collect();
    (msgs, meta)
}

/// Every message published during a scene is in that scene's file exactly
/// once, except exact duplicate images (skipped); anything else in the file
/// is a latched static transform or calibration from before the scene,
/// written at the start. Returns the number of skipped images.
///
/// # Panics
/// On a message missing, doubled or unexpected.
#[must_use]
pub fn check_exactly_once(published: &donkit_cell_tools::cell::Published, path: &Path) -> usize {
    let (msgs, meta) = read_mcap(path);
    assert!(meta.contains_key("scene") && meta.contains_key("recorder"), "{}", path.display());
    let mut in_file: std::collections::HashMap<(String, u64, [u8; 32]), usize> = std::collections::HashMap::new();
    for m in &msgs {
        *in_file.entry((m.topic.clone(), m.publish_time, *blake3::hash(&m.data).as_bytes())).or_default() += 1;
    }
    let mut skipped = 0;
    for key in &published.messages {
        match in_file.remove(key).unwrap_or(0) {
            0 if key.0.ends_with("/image") => skipped += 1,
            1 => {}
            n => panic!("{} @ {}: {n} copies in {}", key.0, key.1, path.display()),
        }
    }
    for (topic, stamp, _) in in_file.keys() {
        assert!(topic == "/tf_static" || topic.ends_with("/camera_info"), "unexpected {topic} @ {stamp}");
    }
    skipped
}

/// The record that follows the header, if it is a metadata record: its name.
///
/// # Panics
/// On an unreadable file.
#[must_use]
pub fn first_record_name(path: &Path) -> Option<String> {
    let buf = std::fs::read(path).expect("reading the file");
    let mut r = mcap::read::LinearReader::new(&buf).expect("linear reader");
    match r.next()?.expect("record") {
        mcap::records::Record::Header(_) => {}
        other => panic!("first record is not the header: {other:?}"),
    }
    match r.next()?.expect("record") {
        mcap::records::Record::Metadata(m) => Some(m.name),
        _ => None,
    }
}

/// Every file under `dir` (relative path → bytes), for byte-identity checks.
///
/// # Panics
/// If the directory cannot be read.
#[must_use]
pub fn all_bytes(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut m = BTreeMap::new();
    let mut stack = vec![dir.to_owned()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("readable directory") {
            let p = e.expect("directory entry").path();
            if p.is_dir() {
                stack.push(p);
            } else {
                m.insert(p.strip_prefix(dir).expect("under dir").to_owned(), std::fs::read(&p).expect("readable file"));
            }
        }
    }
    m
}

/// Seeded damage for the fuzz and corruption tests: a portable generator,
/// a panic catcher that keeps caught panics out of the log, and a watchdog
/// that turns a hang into a failure.
pub mod damage {
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::Arc;
    use std::time::{Duration, Instant};

    /// xorshift64*: the same cases on every run and machine.
    pub struct Gen(pub u64);

    impl Gen {
        /// The next 64 bits.
        pub fn next_u64(&mut self) -> u64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
        }

        /// Uniform in `0..n` (0 when `n` is 0).
        pub fn below(&mut self, n: usize) -> usize {
            usize::try_from(self.next_u64() % (n.max(1) as u64)).unwrap_or(0)
        }
    }

    thread_local! {
        static IN_CASE: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    }

    /// Install the panic hook once: panics inside [`guarded`] are not printed
    /// (they are counted and reported by the caller); any other panic is.
    pub fn quiet_panics_in_cases() {
        let hook = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !IN_CASE.with(std::cell::Cell::get) {
                hook(info);
            }
        }));
    }

    /// Run `f`, catching a panic; `Err` holds its message.
    ///
    /// # Errors
    /// The panic's message when `f` panics.
    pub fn guarded<T>(f: impl FnOnce() -> T) -> Result<T, String> {
        IN_CASE.with(|c| c.set(true));
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
        IN_CASE.with(|c| c.set(false));
        r.map_err(|e| {
            e.downcast_ref::<String>()
                .cloned()
                .or_else(|| e.downcast_ref::<&str>().map(|s| (*s).to_owned()))
                .unwrap_or_default()
        })
    }

    /// A watchdog that aborts the process (a hang) when a case marked with
    /// [`Watchdog::start`] has not been [`Watchdog::stop`]ped within `limit`.
    pub struct Watchdog {
        started_s: Arc<AtomicU64>,
        t0: Instant,
    }

    impl Watchdog {
        /// Start watching, checking every few seconds.
        #[must_use]
        pub fn new(limit: Duration, what: &'static str) -> Self {
            let started_s = Arc::new(AtomicU64::new(u64::MAX));
            let t0 = Instant::now();
            let s = Arc::clone(&started_s);
            std::thread::spawn(move || loop {
                std::thread::sleep(Duration::from_secs(2));
                let at = s.load(Ordering::Relaxed);
                if at != u64::MAX && t0.elapsed().as_secs().saturating_sub(at) > limit.as_secs() {
                    eprintln!("{what}: a case has run for more than {limit:?}: a hang");
                    std::process::abort();
                }
            });
            Self { started_s, t0 }
        }

        /// A case begins.
        pub fn start(&self) {
            self.started_s.store(self.t0.elapsed().as_secs(), Ordering::Relaxed);
        }

        /// The case returned.
        pub fn stop(&self) {
            self.started_s.store(u64::MAX, Ordering::Relaxed);
        }
    }
}

/// A small simulated dataset for damage tests: three tiny wrist sequences
/// (`seq-a`, `seq-b`, `seq-c`; 160×120) recorded under `root/rec`, and the
/// dataset `preprocess shard --folds 3` makes of them (with geometric pairs
/// and match tables) in `root/ds`. Returns (recordings, dataset).
///
/// # Panics
/// If the simulator or the pipeline fails.
#[must_use]
pub fn small_dataset(root: &Path) -> (PathBuf, PathBuf) {
    small_dataset_with(root, |_| {})
}

/// The settings of [`small_dataset`]: 2 pairs per frame, 2 samples per
/// shard, 3 folds, small tables.
///
/// # Panics
/// Never (the settings are constant).
#[must_use]
pub fn small_settings() -> donkit_preprocess::settings::ShardSettings {
    serde_json::from_str(
        r#"{"pairs": {"fixed": 2}, "correspondences": 16, "samples_per_shard": 2, "folds": 3,
            "tables": {"geometric_pairs": 6, "geometric_correspondences": 8, "match_pairs": 6, "match_keypoints": 8,
                       "min_baseline_m": 0.0005, "min_rotation_deg": 0.05}}"#,
    )
    .expect("the small settings parse")
}

/// [`small_dataset`] with its settings changed by `adjust` first.
///
/// # Panics
/// If the simulator or the pipeline fails.
#[must_use]
pub fn small_dataset_with(
    root: &Path,
    adjust: impl FnOnce(&mut donkit_preprocess::settings::ShardSettings),
) -> (PathBuf, PathBuf) {
    use donkit_sim::cell::{SceneSpec, SimScene};
    use donkit_sim::mcap_out::{write_scene, McapOptions};
    use donkit_sim::motion::PathKind;
    let s = cells::small();
    let rec = root.join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    for spec in [
        SceneSpec::sequence("seq-a", PathKind::Orbit, 6, 1),
        SceneSpec::sequence("seq-b", PathKind::Zoom, 6, 2),
        SceneSpec::sequence("seq-c", PathKind::Orbit, 5, 3),
    ] {
        write_scene(&SimScene::new(&s, &spec), &rec.join(format!("{}.mcap", spec.id)), McapOptions::default()).unwrap();
    }
    let mut settings = small_settings();
    adjust(&mut settings);
    let out = root.join("ds");
    donkit_preprocess::dataset::run(&donkit_preprocess::dataset::RunOptions {
        inputs: vec![rec.clone()],
        output: out.clone(),
        settings,
        progress: false,
    })
    .unwrap();
    (rec, out)
}

/// Scoring of table rows against the simulated cell's exact truth (shared by
/// the tables tests of our recordings and of ROS 2 bags).
pub mod truth {
    use donkit_format::npy::{parse_npz, Array};
    use donkit_sim::cell::SimScene;
    use donkit_sim::scene::ID_FIRST_OBJECT;
    use std::collections::BTreeMap;

    /// The arrays of a table file (`matches/…npz`, `geometric/…npz`) by name.
    ///
    /// # Panics
    /// If the file is missing or not an npz.
    #[must_use]
    pub fn tables(path: &std::path::Path) -> BTreeMap<String, Array> {
        parse_npz(&std::fs::read(path).unwrap()).unwrap().into_iter().collect()
    }

    /// Errors of table rows against the truth, and how many leak or miss objects.
    #[derive(Debug, Default)]
    pub struct Score {
        /// Pixel errors of the matches that are visible in B.
        pub errs: Vec<f64>,
        /// Matches whose true point is occluded in B.
        pub leaks: usize,
        /// Keypoints of A that are not on an object.
        pub off_object: usize,
        /// Matches scored.
        pub n: usize,
    }

    impl Score {
        /// The `f` quantile of the errors.
        ///
        /// # Panics
        /// With no errors.
        #[must_use]
        pub fn q(&self, f: f64) -> f64 {
            let mut e = self.errs.clone();
            e.sort_by(f64::total_cmp);
            e[((e.len() - 1) as f64 * f) as usize]
        }
    }

    /// Whether the world point `p` (on a surface of the scene) is seen by
    /// the camera of `tb`, exactly: the ray from B's centre towards `p`
    /// first hits the scene at `p` (within 10 µm), and `p` projects inside
    /// B's image (sequences: the heap of [`SimScene::scene`]).
    #[must_use]
    pub fn visible_exactly(sim: &SimScene, tb: &donkit_sim::cell::FrameTruth, p: [f64; 3]) -> bool {
        let c = tb.world_from_camera.translation;
        let d = [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
        let dist = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let pb = tb.world_from_camera.inverse().transform_point(p);
        let inside = tb.intrinsics.project(pb).is_some_and(|[u, v]| {
            u >= -0.5 && v >= -0.5 && u < f64::from(tb.frame.width) - 0.5 && v < f64::from(tb.frame.height) - 0.5
        });
        inside
            && sim.scene.cast(c, [d[0] / dist, d[1] / dist, d[2] / dist]).is_some_and(|h| {
                let e = [h.point[0] - c[0], h.point[1] - c[1], h.point[2] - c[2]];
                (e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).sqrt() >= dist - 1e-5
            })
    }

    /// Score one row: keypoints `uv_a` in frame `fa` against their matches
    /// `uv_b` in frame `fb` (NaN = not visible), through the true poses and
    /// the camera's lens model; `objects` also counts keypoints off objects.
    ///
    /// # Panics
    /// If a true point is behind camera B.
    pub fn score_row(sim: &SimScene, fa: u32, fb: u32, uv_a: &[f64], uv_b: &[f64], s: &mut Score, objects: bool) {
        let (ta, tb) = (sim.truth(fa), sim.truth(fb));
        let w = ta.frame.width as usize;
        let b_from_world = tb.world_from_camera.inverse();
        for (a, b) in uv_a.chunks(2).zip(uv_b.chunks(2)) {
            if b[0].is_nan() {
                continue;
            }
            s.n += 1;
            let i = a[1] as usize * w + a[0] as usize;
            if objects && ta.frame.object_id[i] < ID_FIRST_OBJECT {
                s.off_object += 1;
            }
            let p = ta.frame.world_xyz[i];
            let pb = b_from_world.transform_point(p);
            let [ub, vb] = tb.intrinsics.project(pb).unwrap();
            if visible_exactly(sim, &tb, p) {
                s.errs.push(((b[0] - ub).powi(2) + (b[1] - vb).powi(2)).sqrt());
            } else {
                s.leaks += 1;
            }
        }
    }
}

/// The occlusion check of the geometric tables against the simulator's
/// exact visibility: which object pixels of A the check keeps in B, how
/// many of those B does not actually see (leaks), how many of the truly
/// visible ones it keeps (recall), and the pixel error of the kept ones.
pub mod occlusion {
    use donkit_format::settings::Tolerance;
    use donkit_preprocess::geometric::{b_from_a, project, Depth, Projection, View};
    use donkit_sim::cell::{FrameTruth, SimScene};
    use donkit_sim::scene::ID_FIRST_OBJECT;

    /// Counts over all pairs measured.
    #[derive(Debug, Default, Clone)]
    pub struct Figures {
        /// Frame pairs.
        pub pairs: usize,
        /// Object pixels of A (on the stride grid) exactly visible in B.
        pub visible: usize,
        /// Object pixels the check keeps.
        pub kept: usize,
        /// Kept pixels B does not see.
        pub leaks: usize,
        /// Pixel errors of the kept, visible pixels.
        pub errs: Vec<f64>,
    }

    impl Figures {
        /// Leaks as a fraction of the kept pixels.
        #[must_use]
        pub fn leak_fraction(&self) -> f64 {
            self.leaks as f64 / self.kept.max(1) as f64
        }
        /// Kept visible pixels as a fraction of the visible ones.
        #[must_use]
        pub fn recall(&self) -> f64 {
            (self.kept - self.leaks) as f64 / self.visible.max(1) as f64
        }
        /// The `q` quantile of the errors (0 with none).
        #[must_use]
        pub fn quantile(&self, q: f64) -> f64 {
            let mut e = self.errs.clone();
            e.sort_by(f64::total_cmp);
            e.get(((e.len().max(1) - 1) as f64 * q).round() as usize).copied().unwrap_or(0.0)
        }
        /// One line of figures.
        #[must_use]
        pub fn line(&self) -> String {
            format!(
                "{} pairs, kept {} of {} visible object pixels (recall {:.2} %, {:.0} per pair), leaks {} = {:.3} % of kept, median {:.3} px, p99 {:.3} px",
                self.pairs,
                self.kept,
                self.visible,
                self.recall() * 100.0,
                self.kept as f64 / self.pairs.max(1) as f64,
                self.leaks,
                self.leak_fraction() * 100.0,
                self.quantile(0.5),
                self.quantile(0.99)
            )
        }
        /// Add another set of figures.
        pub fn add(&mut self, o: &Self) {
            self.pairs += o.pairs;
            self.visible += o.visible;
            self.kept += o.kept;
            self.leaks += o.leaks;
            self.errs.extend_from_slice(&o.errs);
        }
    }

    /// The depth image as preprocess decodes the published `16UC1` frame.
    #[must_use]
    pub fn published_depth(sim: &SimScene, t: &FrameTruth) -> Depth {
        let mm = donkit_sim::render::depth_mm(&sim.measured_depth_m(t));
        Depth::millimetres(t.frame.width, t.frame.height, mm)
    }

    /// Measure the check on frame pairs `(a, b)` of a sequence scene, over
    /// A's object pixels on a `stride` grid, with tolerance `tol`.
    ///
    /// # Panics
    /// If a frame index is out of range.
    #[must_use]
    pub fn measure(sim: &SimScene, pairs: &[(u32, u32)], stride: u32, tol: &Tolerance) -> Figures {
        let mut frames: std::collections::BTreeMap<u32, (FrameTruth, Depth)> = std::collections::BTreeMap::new();
        for &(a, b) in pairs {
            for i in [a, b] {
                frames.entry(i).or_insert_with(|| {
                    let t = sim.truth(i);
                    let d = published_depth(sim, &t);
                    (t, d)
                });
            }
        }
        let mut f = Figures { pairs: pairs.len(), ..Figures::default() };
        for &(a, b) in pairs {
            let ((ta, da), (tb, db)) = (&frames[&a], &frames[&b]);
            let va = View { k: &ta.intrinsics, world_from_camera: ta.world_from_camera, depth: da };
            let vb = View { k: &tb.intrinsics, world_from_camera: tb.world_from_camera, depth: db };
            let rel = b_from_a(&va, &vb);
            let b_from_world = tb.world_from_camera.inverse();
            let w = ta.frame.width;
            for v in (0..ta.frame.height).step_by(stride as usize) {
                for u in (0..w).step_by(stride as usize) {
                    let i = (v * w + u) as usize;
                    if ta.frame.object_id[i] < ID_FIRST_OBJECT {
                        continue;
                    }
                    let p = ta.frame.world_xyz[i];
                    let seen = super::truth::visible_exactly(sim, tb, p);
                    f.visible += usize::from(seen);
                    if let Projection::Visible { u: ub, v: vb, .. } = project(&va, &vb, &rel, u, v, tol) {
                        f.kept += 1;
                        if seen {
                            let [tu, tv] = tb.intrinsics.project(b_from_world.transform_point(p)).unwrap();
                            f.errs.push((ub - tu).hypot(vb - tv));
                        } else {
                            f.leaks += 1;
                        }
                    }
                }
            }
        }
        f
    }

    /// Pairs of a sequence of `frames` frames: every `(i, j)` with
    /// `min_gap ≤ j − i ≤ max_gap`.
    #[must_use]
    pub fn pairs(frames: u32, min_gap: u32, max_gap: u32) -> Vec<(u32, u32)> {
        (0..frames).flat_map(|i| (i + min_gap..=(i + max_gap).min(frames - 1)).map(move |j| (i, j))).collect()
    }
}

/// The simulated cells of the tests: small cameras, so that a dataset of
/// several scenes is made in seconds.
pub mod cells {
    use donkit_schemas::calib::Intrinsics;
    use donkit_sim::cell::CellSettings;

    /// A 160×120 wrist camera and the default bin camera.
    #[must_use]
    pub fn small_wrist() -> CellSettings {
        let mut s = CellSettings::default();
        s.wrist.intrinsics = Intrinsics::new(160, 120, 150.0, 151.0, 81.3, 58.9);
        s
    }

    /// A 160×120 wrist camera and a 162×100 bin camera.
    #[must_use]
    pub fn small() -> CellSettings {
        let mut s = small_wrist();
        s.bin.intrinsics = Intrinsics::new(162, 100, 148.0, 148.0, 80.6, 50.1);
        s
    }

    /// A 320×240 wrist camera and the default bin camera.
    #[must_use]
    pub fn qvga() -> CellSettings {
        let mut s = CellSettings::default();
        s.wrist.intrinsics = Intrinsics::new(320, 240, 307.0, 308.0, 161.2, 119.1);
        s
    }

    /// `s` with the wrist camera at 2 Hz: frames 0.5 s apart, real motion
    /// between them.
    #[must_use]
    pub fn moving(mut s: CellSettings) -> CellSettings {
        s.wrist.rate_hz = 2.0;
        s
    }
}

/// A JSON document without its `source_file` fields (an input's name).
/// # Panics
/// If `b` is not JSON or names no source file.
#[must_use]
pub fn without_source_file(b: &[u8], what: &str) -> Vec<u8> {
    fn strip(v: &mut serde_json::Value) -> usize {
        match v {
            serde_json::Value::Object(m) => {
                usize::from(m.remove("source_file").is_some()) + m.values_mut().map(strip).sum::<usize>()
            }
            serde_json::Value::Array(a) => a.iter_mut().map(strip).sum(),
            _ => 0,
        }
    }
    let mut v: serde_json::Value = serde_json::from_slice(b).unwrap();
    assert!(strip(&mut v) > 0, "{what} names its source file");
    serde_json::to_vec(&v).unwrap()
}

/// Every file of a dataset but the manifest (which lists the inputs by name
/// and hash), shards member by member, and the frame tables' and samples'
/// `source_file` (the input's name: `x.bag` or `x/x.mcap`) taken out: what
/// must not depend on the container.
/// # Panics
/// If a shard does not read back.
#[must_use]
pub fn dataset_bytes(root: &Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let mut out = std::collections::BTreeMap::new();
    for (p, b) in all_bytes(root) {
        let name = p.display().to_string();
        if name == "manifest.json" {
            continue;
        }
        if p.extension().is_some_and(|e| e == "tar") {
            for m in donkit_format::tar::TarReader::new(&b[..]) {
                let m = m.unwrap();
                let data = if m.name.ends_with(".meta.json") { without_source_file(&m.data, &m.name) } else { m.data };
                out.insert(format!("{name}:{}", m.name), data);
            }
        } else if name.starts_with("frames/") {
            out.insert(name.clone(), without_source_file(&b, &name));
        } else {
            out.insert(name, b);
        }
    }
    out
}

/// `rosbags-convert` (the venv's, the independent converter users run) of
/// the ROS 1 bag `src` into the rosbag2 MCAP bag `dst`.
///
/// # Panics
/// If the converter fails.
pub fn rosbags_convert(src: &Path, dst: &Path) {
    let convert = python().parent().unwrap().join("rosbags-convert");
    let st = std::process::Command::new(&convert)
        .arg("--src")
        .arg(src)
        .arg("--dst")
        .arg(dst)
        .args(["--dst-storage", "mcap"])
        .status()
        .unwrap();
    assert!(st.success(), "rosbags-convert {}", src.display());
}

/// A Garage server on loopback with one bucket and a key that may read and
/// write it: the object-store tests' fixture.
pub mod s3 {
    use donkit_cell_tools::s3server::{garage_binary, AccessKey, S3Server};
    use std::collections::BTreeMap;
    use std::path::Path;

    /// The running server, its bucket and key.
    pub struct Bucket {
        /// The server (killed when dropped).
        pub server: S3Server,
        /// The bucket's name.
        pub name: String,
        /// A key with read and write access to it.
        pub key: AccessKey,
    }

    impl Bucket {
        /// Start a server with its data under `dir`, a bucket `name` and a
        /// read-write key.
        ///
        /// # Panics
        /// If the server cannot be installed or started.
        #[must_use]
        pub fn start(dir: &Path, name: &str) -> Self {
            let bin = garage_binary(&super::workspace_root());
            let server = S3Server::start(&bin, dir).expect("starting garage");
            server.create_bucket(name).expect("bucket create");
            let key = server.create_key("donkit-tests").expect("key create");
            server.allow(name, &key, true).expect("bucket allow");
            let me = Self { server, name: name.to_owned(), key };
            // Every later URL of the bucket in this process reaches this server.
            donkit_storage::configure_bucket(&me.url(""), me.options());
            me
        }

        /// `s3://NAME/rel`.
        #[must_use]
        pub fn url(&self, rel: &str) -> String {
            format!("s3://{}/{}", self.name, rel.trim_start_matches('/'))
        }

        /// The store settings of the read-write key.
        #[must_use]
        pub fn options(&self) -> BTreeMap<String, String> {
            self.server.options(&self.key)
        }

        /// The remote of `rel` with the read-write key.
        ///
        /// # Panics
        /// If the URL does not parse.
        #[must_use]
        pub fn remote(&self, rel: &str) -> donkit_storage::Remote {
            match donkit_storage::Location::parse_with(&self.url(rel), &self.options()).expect("an s3 URL") {
                donkit_storage::Location::Remote(r) => r,
                donkit_storage::Location::Local(_) => unreachable!("s3:// is remote"),
            }
        }

        /// Set the read-write key's environment on `cmd` (and clear any
        /// AWS profile of the machine's).
        pub fn env<'c>(&self, cmd: &'c mut std::process::Command) -> &'c mut std::process::Command {
            cmd.env_remove("AWS_PROFILE").envs(self.server.env(&self.key))
        }
    }

    /// Every object under `r`, by name.
    ///
    /// # Panics
    /// If the store fails.
    #[must_use]
    pub fn bucket_bytes(r: &donkit_storage::Remote) -> BTreeMap<String, Vec<u8>> {
        r.list("").expect("list").into_iter().map(|o| (o.rel.clone(), r.get(&o.rel).expect("get").to_vec())).collect()
    }

    /// Every file under `dir`, by relative name.
    #[must_use]
    pub fn local_bytes(dir: &Path) -> BTreeMap<String, Vec<u8>> {
        super::all_bytes(dir).into_iter().map(|(p, b)| (p.display().to_string(), b)).collect()
    }

    /// The same names with the same bytes.
    ///
    /// # Panics
    /// If they differ (naming the first file that does).
    pub fn assert_same(bucket: &BTreeMap<String, Vec<u8>>, local: &BTreeMap<String, Vec<u8>>, what: &str) {
        assert_eq!(bucket.keys().collect::<Vec<_>>(), local.keys().collect::<Vec<_>>(), "{what}: the same files");
        for (name, b) in bucket {
            assert!(*b == local[name], "{what}: {name} differs from the local run's");
        }
    }
}
